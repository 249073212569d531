from setuptools import find_packages, setup

package_name = 'sea_task'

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
        'The learning problem without torch: the reward, the desired-force trajectories F_d(t) and the '
        "formulation's configuration."
    ),
    license='Apache-2.0',
)
