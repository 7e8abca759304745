from glob import glob

from setuptools import find_packages, setup

package_name = 'actuation_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', sorted(glob('launch/*.launch.py') + glob('launch/*.launch.xml'))),
        ('share/' + package_name + '/config', sorted(glob('config/*.yaml'))),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='actuation-sim developers',
    maintainer_email='dev@example.com',
    description='Starting the whole HA/EHA system: launch files (Python and XML), the runner, scenarios, the '
                'monolithic reference, the demo, the FCC emulator, studies, and their configs.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'run = actuation_core.entry:runner',
            'monolithic = actuation_bringup.monolithic:main',
            'closed_loop = actuation_bringup.closed_loop:main',
            'monitor_thresholds = actuation_bringup.monitor_study:main',
            'study = actuation_bringup.study:main',
            'fcc_response = actuation_bringup.fcc_response:main',
            'fcc_emulator = actuation_core.entry:fcc_emulator',
        ],
    },
)
