"""ament_python package cartpend_ros (also installs with pip into a virtual environment)."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'cartpend_ros'
# The one version number; test/test_package.py checks that package.xml says the same.
version = '0.1.0'

setup(
    name=package_name,
    version=version,
    packages=find_packages(exclude=['test', 'test.*', 'bench']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', sorted(glob('config/*.yaml'))),
        ('share/' + package_name + '/scripts', sorted(glob('scripts/*.py'))),
    ],
    package_data={package_name: ['py.typed', 'analysis/cartpend.mplstyle']},
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='cartpend_ros developers',
    maintainer_email='dev@cartpend-ros.local',
    description='Attacked-actuator experiments on a cart-pendulum robot (ROS 2 Jazzy).',
    license='Apache-2.0',
    python_requires='>=3.11',
    entry_points={
        'console_scripts': [
            'cartpend = cartpend_ros.cli:main',
            'plant = cartpend_ros.nodes.plant:main',
            'ismc_controller = cartpend_ros.nodes.controller:main',
            'fdi_attacker = cartpend_ros.nodes.attacker:main',
            'attack_detector = cartpend_ros.nodes.detector:main',
            'recorder = cartpend_ros.nodes.recorder:main',
        ],
    },
)
