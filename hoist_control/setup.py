from glob import glob

from setuptools import find_packages, setup

package_name = 'hoist_control'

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
    description=('Tension controllers (none, PI, BC, TDO-BC, CDO-BC, MDOBC) and the '
                 'controller node.'),
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'controller = hoist_control.controller_node:main',
        ],
    },
)
