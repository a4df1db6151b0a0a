from glob import glob

from setuptools import find_packages, setup

package_name = 'hoist_msgs_py'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['py.typed', 'dds/*.xml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='hoist-tension maintainers',
    maintainer_email='maintainers@hoist-tension.invalid',
    description=('Topic contract (names, types, channel order, units, QoS), bag '
                 'recorder and replay for the hoist tension-control graph.'),
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'recorder = hoist_msgs_py.recorder_node:main',
            'hoist-replay = hoist_msgs_py.replay_node:main',
            'live_view = hoist_msgs_py.live_view_node:main',
            'hoist_container = hoist_msgs_py.container:main',
            'hoist-lifecycle = hoist_msgs_py.lifecycle_cli:main',
        ],
    },
)
