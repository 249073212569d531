from setuptools import find_packages, setup

package_name = 'sea_console'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    # The page and its vendored plotting library are served by the node itself (no CDN).
    package_data={package_name: ['static/*.html', 'static/*.js', 'static/*.css', 'static/vendor/uplot/*']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='SEA RL maintainers',
    maintainer_email='maintainers@sea-rl.org',
    description='Web console (phone and desktop) and Foxglove live view of the stand, with remote shutoff.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'console = sea_console.main:main',
        ],
    },
)
