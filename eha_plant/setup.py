from glob import glob

from setuptools import find_packages, setup

package_name = 'eha_plant'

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
    description='Electro-hydrostatic actuator (EHA) plant node of the HA/EHA actuation simulation.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'eha_plant = actuation_core.entry:eha_plant',
        ],
    },
)
