from glob import glob

from setuptools import find_packages, setup

package_name = 'actuation_core'

data_files = [
    ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
    ('share/' + package_name, ['package.xml']),
]
config_files = sorted(glob('config/*.yaml') + glob('config/*.xml'))
if config_files:
    data_files.append(('share/' + package_name + '/config', config_files))
scenario_files = sorted(glob('config/scenarios/*.yaml'))
if scenario_files:
    data_files.append(('share/' + package_name + '/config/scenarios', scenario_files))

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=data_files,
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='actuation-sim developers',
    maintainer_email='dev@example.com',
    description='Shared models, parameters and coupling of the HA/EHA actuation simulation; process runner and monolithic reference.',
    license='Apache-2.0',
)
