<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>pose_interp</name>
  <version>0.1.0</version>
  <description>
    Poses at any timestamp from sparse pose sources: a node that keeps a cumulative SO(3) spline
    and a translation spline per source and serves interpolated and averaged poses at arbitrary
    stamps, and the same core as an offline tool over bags and trajectory files.
  </description>
  <maintainer email="pose_interp@example.com">pose_interp maintainers</maintainer>
  <license>Apache-2.0</license>

  <depend>pose_interp_interfaces</depend>

  <!-- setup.py compiles the spline method's C kernels (pose_interp/core/_ext/spline.c, the C API
       of Python only, no numpy headers): the Python headers and setuptools are needed to build,
       and a C compiler (gcc, which a ROS build machine has from build-essential). -->
  <buildtool_depend>python3-setuptools</buildtool_depend>
  <build_depend>python3-dev</build_depend>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- Bags (.db3 and .mcap) are read and written with rosbags; no rosbag2 Python API is needed.
       The mcap library is used by the tests only, as an independent reader; rosdistro has no
       rosdep key for it (pip install mcap). -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- Progress bars of the offline tool (pose_interp.cli.progress). -->
  <exec_depend>python3-tqdm</exec_depend>
  <!-- The offline tool's jobs and scheduler options (many inputs on a Dask cluster) need dask
       and distributed, which have no rosdep key: pip install dask distributed. Without them
       those options are refused with one line naming them; the rest of the tool needs neither. -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-matplotlib</test_depend>
  <test_depend>ament_copyright</test_depend>
  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
