"""Package set-up of fes_controller (ament_python)."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'fes_controller'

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
        'Receding-horizon optimal controller (CasADi) tracking hip and knee trajectories '
        'with minimal stimulation (paper eq. 8).'
    ),
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'controller = fes_controller.controller_node:main',
            'feasibility = fes_controller.feasibility:main',
        ],
    },
)
