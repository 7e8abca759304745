from glob import glob

from setuptools import find_packages, setup

package_name = 'sync_controller'

data_files = [
    ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
    ('share/' + package_name, ['package.xml']),
]
config_files = sorted(glob('config/*.yaml'))
if config_files:
    data_files.append(('share/' + package_name + '/config', config_files))

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=data_files,
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='actuation-sim developers',
    maintainer_email='dev@example.com',
    description='Synchronisation (force-fighting) controller of the HA/EHA actuators: trajectory, feed-forward + fuzzy PI, coupling fuzzy PID, PID baseline, robust controller, supervisor, fault monitor.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'sync_controller = actuation_core.entry:sync_controller',
        ],
    },
)
