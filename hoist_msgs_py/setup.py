from glob import glob

from setuptools import find_packages, setup

package_name = 'hoist_msgs_py'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['py.typed', 'dds/*.xml', 'scenarios/*.yaml',
                                 'scenarios/sensitivity/*.yaml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/scenarios', glob(package_name + '/scenarios/*.yaml')),
        ('share/' + package_name + '/scenarios/sensitivity',
         glob(package_name + '/scenarios/sensitivity/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='hoist-tension maintainers',
    maintainer_email='maintainers@hoist-tension.invalid',
    description=('Topic contract (names, types, channel order, units, QoS), the rig '
                 'description (scenarios) and the node runtime of the hoist graph.'),
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'hoist_container = hoist_msgs_py.container:main',
            'hoist-lifecycle = hoist_msgs_py.lifecycle_cli:main',
        ],
    },
)
