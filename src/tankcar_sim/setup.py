"""ament_python package tankcar_sim (also pip-installable)."""
from glob import glob

from setuptools import find_packages, setup

package_name = 'tankcar_sim'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    # Config YAML lives inside the Python package (found by importlib.resources
    # in every install mode) and is also installed to share/ as ROS expects.
    package_data={package_name: ['config/*.yaml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob(package_name + '/config/*.yaml')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.xml')),
    ],
    install_requires=['tankcar_ros', 'tankcar_track', 'tankcar_lqr', 'numpy', 'scipy', 'numba', 'PyYAML',
                      'matplotlib', 'rosbags', 'mcap'],
    zip_safe=True,
    maintainer='tankcar maintainers',
    maintainer_email='maintainers@tankcar.dev',
    description=('22-DOF partially filled tank car on two Y25 bogies with LQR active suspension: '
                 'model, simulation, plant/actuator/recorder nodes and the tankcar CLI.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'plant = tankcar_sim.nodes.plant:main',
            'actuator = tankcar_sim.nodes.actuator:main',
            'recorder = tankcar_sim.nodes.recorder:main',
            'tankcar = tankcar_sim.cli:main',
        ],
    },
)
