from setuptools import find_packages, setup

package_name = 'sea_safety'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        # The parameter files live at the workspace root (config/); each package
        # installs its own so that `ros2 run` finds them from any directory.
        ('share/' + package_name + '/config', ['../../config/safety.yaml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='SEA RL maintainers',
    maintainer_email='maintainers@sea-rl.org',
    description=(
        'Safety supervisor: the only publisher of /current_cmd; saturation, learning boundary, e-stop, curren'
        't clamp, staleness, remote shutoff.'
    ),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'supervisor = sea_safety.supervisor_node:main',
        ],
    },
)
