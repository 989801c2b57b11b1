#!/usr/bin/env bash
# Build one ament_cmake rosidl package against the ROS wheels of a venv and install it into the
# venv prefix, so that the venv's python imports it with no environment variables.
#
# usage: tools/build_interfaces.sh VENV PACKAGE_DIR BUILD_DIR
#
# The CMake output goes to BUILD_DIR/build.log; on failure the script prints one line naming the
# step, then the log's last lines, and exits non-zero.
set -euo pipefail

venv=$(cd "$1" && pwd)
src=$(cd "$2" && pwd)
build=$3
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
name=$(basename "$src")
log_tail_lines=${POSE_INTERP_LOG_TAIL:-25}

# A build folder configured for another source folder or venv (a moved clone) cannot be reused.
cache=$build/CMakeCache.txt
if [ -f "$cache" ] && ! { grep -qxF "CMAKE_HOME_DIRECTORY:INTERNAL=$src" "$cache" \
        && grep -qxF "CMAKE_INSTALL_PREFIX:PATH=$venv" "$cache"; }; then
    rm -rf "$build"
fi
mkdir -p "$build"
build=$(cd "$build" && pwd)
log=$build/build.log
: > "$log"

fail() {
    local first
    first=$(grep -m 1 -E 'CMake Error|[Ee]rror:' "$log" || true)
    echo "error: $name: $1 failed; full log: $log (last $log_tail_lines lines below)" >&2
    [ -z "$first" ] || echo "  first error: $first" >&2
    tail -n "$log_tail_lines" "$log" | sed 's/^/    /' >&2
    exit 1
}

# The wheels put cmake, ninja and the ament configs into the venv; rosidl finds its typesupports
# through the ament index, which lives under the same prefix.
export PATH="$venv/bin:$PATH"
export CMAKE_PREFIX_PATH="$venv${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
export AMENT_PREFIX_PATH="$venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export VIRTUAL_ENV="$venv"

{
    echo "== configure $name"
    cmake -S "$src" -B "$build" -G Ninja \
        -DCMAKE_BUILD_TYPE=Release \
        -DCMAKE_INSTALL_PREFIX="$venv" \
        -DCMAKE_PROJECT_INCLUDE="$here/cmake/strip_foreign_includes.cmake" \
        -DPython3_EXECUTABLE="$venv/bin/python" \
        -DPython3_FIND_VIRTUALENV=ONLY \
        -DBUILD_TESTING=OFF
} >> "$log" 2>&1 || fail 'cmake configure'
{
    echo "== build $name"
    cmake --build "$build" --parallel 2
} >> "$log" 2>&1 || fail 'cmake build'
{
    echo "== install $name"
    cmake --install "$build"
} >> "$log" 2>&1 || fail 'cmake install'
