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
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='actuation-sim developers',
    maintainer_email='dev@example.com',
    description='Launch files (Python and XML) that start the whole HA/EHA system.',
    license='Apache-2.0',
)
