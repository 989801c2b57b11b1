#!/usr/bin/env bash
# Build one of the rcl GetPose benchmark programs against the ROS wheels of a venv.
#
# usage: benchmarks/c_client/build.sh VENV OUT [PROGRAM]
#
# PROGRAM is get_pose_client (the default: the client) or trivial_server (the constant-answer
# server). Compiles PROGRAM.c of this folder with $CC (default gcc) into the executable OUT,
# with every VENV/include/* directory on the include path and the libraries from VENV/lib;
# both programs with the same flags and libraries. The binary
# carries an rpath to VENV/lib and to the wheels' vendored library folders
# (VENV/lib/python3*/site-packages/ros_*.libs, which hold e.g. the renamed tinyxml2 and lttng-ust
# that librcl.so needs), so it runs without LD_LIBRARY_PATH. Writes nothing but OUT (and a
# temporary log under $TMPDIR). On failure prints one line on stderr and exits non-zero.
set -eu

fail() {
    echo "build.sh: $*" >&2
    exit 1
}

usage='usage: benchmarks/c_client/build.sh VENV OUT [get_pose_client|trivial_server]'
if [ "$#" -ne 2 ] && [ "$#" -ne 3 ]; then
    echo "$usage" >&2
    exit 2
fi
program=${3:-get_pose_client}
case "$program" in
    get_pose_client | trivial_server) ;;
    *)
        echo "build.sh: unknown PROGRAM '$program'; $usage" >&2
        exit 2
        ;;
esac
[ -d "$1" ] || fail "venv not found: $1"
venv=$(cd "$1" && pwd -P)
out=$2
src=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd -P)/$program.c
cc=${CC:-gcc}
out_dir=$(dirname "$out")

command -v "$cc" > /dev/null 2>&1 || fail "no C compiler: '$cc' not found (set CC)"
[ -f "$src" ] || fail "source not found: $src"
[ -d "$out_dir" ] || fail "output folder not found: $out_dir"
[ -d "$venv/include" ] || fail "no include folder in the venv: $venv/include"
[ -d "$venv/lib" ] || fail "no lib folder in the venv: $venv/lib"

# The headers the two programs include, each under VENV/include/<package>/ (the Humble+
# layout). Both programs are built with the same lists, so either builds where the other does.
for header in rcl/rcl/rcl.h rmw/rmw/types.h rosidl_runtime_c/rosidl_runtime_c/string_functions.h \
        rosidl_runtime_c/rosidl_runtime_c/primitives_sequence_functions.h \
        builtin_interfaces/builtin_interfaces/msg/time.h \
        geometry_msgs/geometry_msgs/msg/pose_stamped.h geometry_msgs/geometry_msgs/msg/twist.h \
        pose_interp_interfaces/pose_interp_interfaces/srv/get_pose.h; do
    [ -f "$venv/include/$header" ] || fail "header not found: $venv/include/$header"
done

# What the programs' own code calls: rcl and rcutils (errors), the GetPose C type support
# (ROSIDL_GET_SRV_TYPE_SUPPORT), its generated init/fini functions, the Time sequence functions
# (client), the PoseStamped and Twist sequence functions (server) and rosidl_runtime_c (strings,
# the uint8 sequence). The rest (rmw, rmw_fastrtps_cpp, std_msgs, service_msgs, Fast DDS) comes
# in as their dependencies; geometry_msgs is loaded by the client too, as a dependency of
# pose_interp_interfaces, so naming it for both changes nothing that the client loads.
libs=(rcl rcutils
      pose_interp_interfaces__rosidl_typesupport_c pose_interp_interfaces__rosidl_generator_c
      builtin_interfaces__rosidl_generator_c geometry_msgs__rosidl_generator_c rosidl_runtime_c)
for lib in "${libs[@]}"; do
    [ -f "$venv/lib/lib$lib.so" ] || fail "library not found: $venv/lib/lib$lib.so"
done

# The wheels' librcl.so and librmw_dds_common.so list *__rosidl_generator_py.so libraries among
# their dependencies, and those refer to CPython's data symbols (PyExc_RuntimeError,
# _Py_TrueStruct) that the loader must resolve at start-up even though a C program never calls
# them. Inside python the interpreter provides them; here libpython has to be loaded. `-S` keeps
# the venv's python from re-executing itself through the ros_wheels_bootstrapper .pth.
python=$venv/bin/python3
[ -x "$python" ] || fail "no python in the venv: $python (needed to find libpython)"
py_config() {
    "$python" -S -c "import sysconfig; print(sysconfig.get_config_var('$1') or '')"
}
py_libdir=$(py_config LIBDIR) || fail "$python -S failed (needed to find libpython)"
py_soname=$(py_config INSTSONAME) || fail "$python -S failed (needed to find libpython)"
[ -n "$py_libdir" ] && [ -f "$py_libdir/$py_soname" ] && [ "${py_soname%.a}" = "$py_soname" ] \
    || fail "shared libpython not found (LIBDIR '$py_libdir', INSTSONAME '$py_soname')"

includes=()
for dir in "$venv"/include/*/; do
    includes+=(-I "${dir%/}")
done

# DT_RPATH, not the newer DT_RUNPATH: only DT_RPATH also serves the libraries' own dependencies
# (with DT_RUNPATH the loader does not find librcl.so's librcl_interfaces__* libraries)
# and the type support libraries that rosidl_typesupport_c opens with dlopen.
rpaths=(-Xlinker --disable-new-dtags -Xlinker -rpath -Xlinker "$venv/lib"
        -Xlinker -rpath -Xlinker "$py_libdir")
for dir in "$venv"/lib/python3*/site-packages/ros_*.libs; do
    if [ -d "$dir" ]; then
        rpaths+=(-Xlinker -rpath -Xlinker "$dir")
    fi
done

log=$(mktemp "${TMPDIR:-/tmp}/${program}_build.XXXXXX")
trap 'rm -f "$log"' EXIT
if ! "$cc" -std=c11 -D_POSIX_C_SOURCE=200809L -O2 -Wall -Wextra -o "$out" "$src" \
        "${includes[@]}" -L "$venv/lib" "${rpaths[@]}" "${libs[@]/#/-l}" \
        -Xlinker --no-as-needed "$py_libdir/$py_soname" > "$log" 2>&1; then
    first=$(grep -m 1 -E 'error|undefined reference|cannot find' "$log" || head -n 1 "$log")
    fail "$cc failed: ${first:-no output}"
fi
