from setuptools import find_packages, setup

package_name = 'sea_bringup'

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
        'Bring-up of the stand and the training graph (make stand / make train), the ros2 verbs of wheel inst'
        'alls, and the scripted test agent.'
    ),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'scripted_agent = sea_bringup.scripted_agent:main',
        ],
    },
)
