from setuptools import find_packages, setup

package_name = 'sea_cli'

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
    maintainer='SEA RL maintainers',
    maintainer_email='maintainers@sea-rl.org',
    description=(
        'The ros2 verbs of a wheel install without ros2cli: run, node, topic, service and bag, with '
        "ros2cli's syntax."
    ),
    license='Apache-2.0',
)
