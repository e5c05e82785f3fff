from glob import glob

from setuptools import find_packages
from setuptools import setup

package_name = 'belt_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='beltdrive maintainers',
    maintainer_email='maintainers@beltdrive.invalid',
    description=(
        'rclpy helpers shared by the beltdrive nodes: QoS profiles, parameter bridging, '
        'diagnostics, the lifecycle controller-node base.'
    ),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
        ],
    },
)
