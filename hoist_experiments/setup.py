from glob import glob

from setuptools import find_packages, setup

package_name = 'hoist_experiments'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='hoist-tension maintainers',
    maintainer_email='maintainers@hoist-tension.invalid',
    description=('Experiments of the hoist graph: the graph runner, offline and batch runs, '
                 'sweeps, tuning, calibration, analysis and figures.'),
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'hoist-experiment = hoist_experiments.experiment:main',
            'hoist-analyze = hoist_experiments.analyze:main',
            'hoist-sweep = hoist_experiments.sweep:main',
            'hoist-tune = hoist_experiments.tune:main',
            'hoist-calibrate = hoist_experiments.calibrate_cli:main',
        ],
    },
)
