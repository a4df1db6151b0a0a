from glob import glob

from setuptools import find_packages, setup

package_name = 'hoist_observers'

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
    description=('Traditional (TDO) and coupled (CDO) disturbance observers of Zang, '
                 'Chen and Zhao (2022).'),
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'tdo = hoist_observers.tdo_node:main',
            'cdo = hoist_observers.cdo_node:main',
        ],
    },
)
