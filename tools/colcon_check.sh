#!/usr/bin/env bash
# `make colcon-check`: build this checkout in a colcon workspace against the Jazzy wheels of
# .venv, the way docs/node.md tells a Jazzy user to, then run the installed node as `ros2 run`
# would (tools/colcon_check.py).
#
# .venv stands in for /opt/ros/jazzy; colcon lives in a venv of its own (build/colcon/venv, pins
# in tools/requirements-colcon.txt) that sees .venv's packages through a .pth file, as apt's
# colcon sees /opt/ros/jazzy's. The workspace (build/colcon/ws) is made afresh from the files
# git knows (tracked and untracked-but-not-ignored), so the installed tree holds only what a
# clone would.
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
venv=$root/.venv
cvenv=$root/build/colcon/venv
ws=$root/build/colcon/ws
log_dir=$root/build/colcon
pins=$root/tools/requirements-colcon.txt
export PIP_DISABLE_PIP_VERSION_CHECK=1

say() { echo "colcon-check: $*"; }
die() { echo "error: colcon-check: $1" >&2; [ -z "${2:-}" ] || tail -n 30 "$2" | sed 's/^/    /' >&2; exit 1; }

site=$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
pyver=$("$venv/bin/python" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')
if [ ! -x "$cvenv/bin/colcon" ] || ! cmp -s "$pins" "$cvenv/.pins"; then
    say "colcon venv (log: $log_dir/pip-colcon.log)"
    rm -rf "$cvenv"
    mkdir -p "$log_dir"
    base=$("$venv/bin/python" -c 'import sys; print(sys._base_executable)')
    "$base" -m venv "$cvenv"
    echo "$site" > "$cvenv/lib/python$pyver/site-packages/jazzy_venv.pth"
    "$cvenv/bin/pip" install -c "$root/constraints.txt" -r "$pins" > "$log_dir/pip-colcon.log" 2>&1 \
        || die "pip install of colcon failed" "$log_dir/pip-colcon.log"
    cp "$pins" "$cvenv/.pins"
fi

# The wheels' bootstrapper (a .pth in .venv) re-executes .venv's Python with LD_LIBRARY_PATH
# set from sys.prefix; another interpreter gets the same folders here, as setup.bash of
# /opt/ros/jazzy would set them, and the bootstrapper's guard so that it does not re-execute.
ros_ld_path=$("$venv/bin/python" -c 'import ros_wheels_bootstrapper as b; print(b.get_ros_paths())')
export LD_LIBRARY_PATH=$ros_ld_path _ROS_WHEELS_BOOTSTRAP_COMPLETE=1

say "workspace $ws/src/pose_interp"
rm -rf "$ws"
mkdir -p "$ws/src/pose_interp"
(cd "$root" && git ls-files -z --cached --others --exclude-standard \
    | tar --null -T - -cf - 2>/dev/null) | tar -xf - -C "$ws/src/pose_interp"

say "colcon build (log: $log_dir/build.log)"
start_s=$SECONDS
(
    cd "$ws"
    # The stand-in for `source /opt/ros/jazzy/setup.bash`.
    export PATH="$venv/bin:$PATH" AMENT_PREFIX_PATH="$venv" CMAKE_PREFIX_PATH="$venv"
    "$cvenv/bin/colcon" build \
        --base-paths src/pose_interp src/pose_interp/interfaces \
        --cmake-args -DPython3_EXECUTABLE="$venv/bin/python" -DPython3_FIND_VIRTUALENV=ONLY \
        -DBUILD_TESTING=OFF \
        -DCMAKE_PROJECT_INCLUDE="$root/tools/cmake/strip_foreign_includes.cmake"
) > "$log_dir/build.log" 2>&1 || die "colcon build failed" "$log_dir/build.log"
say "built in $((SECONDS - start_s)) s"

# A shell with only the workspace sourced (over the stand-in), as a user's terminal would be.
(
    cd "$ws"
    export PATH="$venv/bin:$PATH" AMENT_PREFIX_PATH="$venv" CMAKE_PREFIX_PATH="$venv"
    set +u
    # shellcheck disable=SC1091
    source install/setup.bash
    set -u
    "$cvenv/bin/python" "$root/tools/ros_env.py" "$cvenv/bin/python" "$root/tools/colcon_check.py" "$ws"
)
