from setuptools import find_packages
from setuptools import setup

package_name = 'belt_live'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='beltdrive maintainers',
    maintainer_email='maintainers@beltdrive.invalid',
    description=(
        'The running beltdrive graph on a local Foxglove WebSocket: live channels, '
        'parameters and the reset service.'
    ),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'belt_live = belt_core.entry:belt_live',
        ],
    },
)
