from glob import glob

from setuptools import find_packages, setup

package_name = 'hoist_bags'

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
    description=('MCAP recording, replay and the Foxglove live view of the hoist graph.'),
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'recorder = hoist_bags.recorder_node:main',
            'hoist-replay = hoist_bags.replay_node:main',
            'live_view = hoist_bags.live_view_node:main',
        ],
    },
)
