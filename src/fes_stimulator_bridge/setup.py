"""Package set-up of fes_stimulator_bridge (ament_python)."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'fes_stimulator_bridge'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='FES walking maintainers',
    maintainer_email='maintainers@fes-walking.invalid',
    description=(
        'Safe 4-channel stimulator bridge: excitation to pulse mapping, mock and '
        'ScienceMode2 serial transports, device emulator.'
    ),
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'stimulator_bridge = fes_stimulator_bridge.bridge_node:main',
            'sciencemode2_emulator = fes_stimulator_bridge.emulator:main',
            'sciencemode1_emulator = fes_stimulator_bridge.emulator_sm1:main',
        ],
    },
)
