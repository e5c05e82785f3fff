from setuptools import find_packages
from setuptools import setup

package_name = 'belt_analysis'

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
    description='Metrics, bag reports, figures, sweeps and the paper comparison (no rclpy).',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'belt_sim = belt_core.entry:belt_sim',
            'belt_report = belt_core.entry:belt_report',
            'belt_sweep = belt_core.entry:belt_sweep',
            'belt_identify = belt_core.entry:belt_identify',
        ],
    },
)
