from setuptools import find_packages, setup

package_name = 'sea_driver'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        # The parameter files live at the workspace root (config/); each package
        # installs its own so that `ros2 run` finds them from any directory.
        ('share/' + package_name + '/config', ['../../config/driver.yaml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='SEA RL maintainers',
    maintainer_email='maintainers@sea-rl.org',
    description=(
        'Driver for the SEA Low-Level Controller: speaks its UDP protocol, publishes the 100 Hz sensor topics'
        '.'
    ),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'driver = sea_driver.driver_node:main',
        ],
    },
)
