from setuptools import find_packages, setup

package_name = 'sea_common'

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
        'The graph runtime every node uses: executor, parameter specs, QoS and topic table, spin and shutdown'
        ', realtime scheduling, the LLC protocol.'
    ),
    license='Apache-2.0',
)
