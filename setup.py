"""Install the ROS 2 package pose_interp (ament_python): its Python package, data and tools."""

from glob import glob

from setuptools import Extension, find_packages, setup

PACKAGE_NAME = 'pose_interp'


def _data_files():
    # Globbed, so that the package installs before config/ and launch/ hold any file.
    files = [
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE_NAME]),
        ('share/' + PACKAGE_NAME, ['package.xml']),
    ]
    for folder, pattern in (('config', 'config/*.yaml'), ('launch', 'launch/*.py')):
        found = sorted(glob(pattern))
        if found:
            files.append(('share/' + PACKAGE_NAME + '/' + folder, found))
    return files


# The spline method's compiled state and kernels (docs/speed.md): plain C on the C API of Python
# only (no numpy headers), so one build serves every numpy version; no -ffast-math (the results
# are held to 1e-12 of the numpy reference).
SPLINE_EXTENSION = Extension(
    'pose_interp.core._ext._spline',
    sources=['pose_interp/core/_ext/spline.c'],
    depends=['pose_interp/core/_ext/buffers.h', 'pose_interp/core/_ext/quaternion.h'],
    extra_compile_args=['-O2'],
)
# The gp method's per-append filter step (the numpy reference is in core/methods/gp.py).
GP_EXTENSION = Extension(
    'pose_interp.core._ext._gp',
    sources=['pose_interp/core/_ext/gp.c'],
    depends=['pose_interp/core/_ext/quaternion.h'],
    extra_compile_args=['-O2'],
)
# One stamp's covariance through a window of samples (the plain-Python reference is in
# core/covariance.py, the *_one functions).
COVARIANCE_EXTENSION = Extension(
    'pose_interp.core._ext._covariance',
    sources=['pose_interp/core/_ext/covariance.c'],
    depends=['pose_interp/core/_ext/buffers.h', 'pose_interp/core/_ext/quaternion.h'],
    extra_compile_args=['-O2'],
)
# The smoothing method's per-append window refit (the numpy reference is in
# core/methods/smoothing.py).
SMOOTHING_EXTENSION = Extension(
    'pose_interp.core._ext._smoothing',
    sources=['pose_interp/core/_ext/smoothing.c'],
    depends=['pose_interp/core/_ext/quaternion.h'],
    extra_compile_args=['-O2'],
)

# A serialized TFMessage's transforms, read in bulk (the Python reader is in ros/cdr.py).
TF_MESSAGE_EXTENSION = Extension(
    'pose_interp.ros._ext.tfmessage',
    sources=['pose_interp/ros/_ext/tfmessage.c'],
    extra_compile_args=['-O2'],
)


setup(
    name=PACKAGE_NAME,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'benchmarks', 'tools']),
    data_files=_data_files(),
    ext_modules=[SPLINE_EXTENSION, GP_EXTENSION, COVARIANCE_EXTENSION, SMOOTHING_EXTENSION,
                 TF_MESSAGE_EXTENSION],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='pose_interp maintainers',
    maintainer_email='pose_interp@example.com',
    description='Poses at any timestamp from sparse pose sources: SO(3) and R^3 splines, '
                'served by a ROS 2 Jazzy node and an offline tool.',
    license='Apache-2.0',
    python_requires='>=3.10',
    entry_points={
        'console_scripts': [
            'pose_interp_node = pose_interp.ros.node:main',
            'pose-interp = pose_interp.cli.main:main',
        ],
    },
)
