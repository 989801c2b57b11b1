#!/usr/bin/env bash
# The steps of `make setup` (the Makefile decides which are stale and calls them in order).
#
# usage: tools/setup.sh STEP [VENV]
#   python       print the interpreter that the venv is made from ($PYTHON, else python3.12, else
#                any CPython >= 3.10 that runs, pyenv versions included)
#   venv         create VENV unless it holds a working interpreter
#   deps         pip install tools/requirements.in under the pins of constraints.txt
#   interfaces   build and install interfaces/pose_interp_interfaces (and the tf2_msgs fallback
#                where tf2_msgs cannot be imported) into the venv prefix
#   project      pip install -e . (console scripts pose_interp_node and pose-interp)
#   check        import rclpy and the interfaces with no variables set, then stamp VENV/.setup-ok
#   compat       create and fill the core-compat venv (numpy 1.26.4, scipy 1.11.4)
#   ext          build the compiled kernels (pose_interp/core/_ext) in place with VENV's Python
#                when their sources are newer than the build (core-compat imports the work tree)
#
# Every step logs to VENV/logs/; a failing step prints one line naming it and the log's tail.
set -euo pipefail

step=${1:?usage: tools/setup.sh STEP [VENV]}
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
venv=$(realpath -m "${2:-$root/.venv}")
logs=$venv/logs
tail_lines=${POSE_INTERP_LOG_TAIL:-25}
export PIP_DISABLE_PIP_VERSION_CHECK=1

say() { echo "setup: $*"; }

die() {
    echo "error: setup: $1" >&2
    if [ -n "${2:-}" ] && [ -f "$2" ]; then
        # pip says why on its ERROR: lines; otherwise show the log's tail.
        if grep -q '^ERROR: ' "$2"; then
            echo "       full log: $2 (pip's errors below)" >&2
            grep '^ERROR: ' "$2" | tail -n "$tail_lines" | cut -c 1-240 | sed 's/^/    /' >&2
        else
            echo "       full log: $2 (last $tail_lines lines below)" >&2
            grep -v "is ignored: it is neither a file nor a directory" "$2" \
                | tail -n "$tail_lines" | cut -c 1-240 | sed 's/^/    /' >&2
        fi
    fi
    exit 1
}

# True when "$@" runs a Python >= 3.10 that can make a venv with pip (Debian's python3 without
# python3-venv has no ensurepip).
runs_py310() {
    "$@" -c 'import sys, venv, ensurepip; sys.exit(0 if sys.version_info >= (3, 10) else 1)' \
        >/dev/null 2>&1
}

find_python() {
    if [ -n "${PYTHON:-}" ]; then
        runs_py310 "$PYTHON" || die "PYTHON=$PYTHON does not run, or is older than 3.10"
        "$PYTHON" -c 'import sys; print(sys.executable)'
        return
    fi
    local minor cand
    local pyenv_root=${PYENV_ROOT:-${HOME:-/root}/.pyenv}
    if command -v pyenv >/dev/null 2>&1; then
        pyenv_root=$(pyenv root)
    fi
    # 3.12 is Jazzy's own Python (Ubuntu 24.04); the wheels exist for 3.10 to 3.14.
    for minor in 3.12 3.13 3.11 3.14 3.10; do
        cand=python$minor
        if command -v "$cand" >/dev/null 2>&1 && runs_py310 "$cand"; then
            "$cand" -c 'import sys; print(sys.executable)'
            return
        fi
        # A pyenv shim fails unless that version is selected, and pyenv may not be on PATH:
        # look at pyenv's installed versions directly, newest patch release first.
        for cand in $(ls -d "$pyenv_root"/versions/"$minor".*/bin/python"$minor" 2>/dev/null \
                | sort -V -r); do
            if runs_py310 "$cand"; then
                echo "$cand"
                return
            fi
        done
    done
    if runs_py310 python3; then
        python3 -c 'import sys; print(sys.executable)'
        return
    fi
    die 'no Python >= 3.10 found; set PYTHON=/path/to/python3.12'
}

make_venv() {
    local target=$1 py
    if [ -x "$target/bin/python" ] && runs_py310 "$target/bin/python"; then
        say "venv $target exists ($("$target/bin/python" -V 2>&1))"
        return
    fi
    py=$(find_python)
    say "creating $target from $py ($("$py" -V 2>&1))"
    rm -rf "$target"
    mkdir -p "$(dirname "$target")"
    "$py" -m venv "$target" > /dev/null 2>&1 || { rm -rf "$target"; die "$py -m venv $target failed"; }
    mkdir -p "$target/logs"
}

pip_install() {
    local target=$1 log=$2 what=$3
    shift 3
    mkdir -p "$(dirname "$log")"
    say "pip: $what (log: ${log#"$root"/})"
    "$target/bin/python" -m pip install --progress-bar off "$@" > "$log" 2>&1 \
        || die "pip install of $what failed" "$log"
}

# tf2_msgs is needed by type name only; build our one-message fallback where no real one exists.
tf2_msgs_needs_fallback() {
    local share=$venv/share/tf2_msgs/package.xml
    if [ -f "$share" ] && grep -q 'Minimal fallback of tf2_msgs' "$share"; then
        return 0  # ours: rebuild it (its sources changed, or the venv was refilled)
    fi
    ! (cd / && clean_env "$venv/bin/python" -c 'import tf2_msgs.msg' >/dev/null 2>&1)
}

# The venv must work on its own: no sourced ROS setup, no bootstrapper state of a parent process.
clean_env() {
    env -u PYTHONPATH -u AMENT_PREFIX_PATH -u LD_LIBRARY_PATH -u _ROS_WHEELS_BOOTSTRAP_COMPLETE "$@"
}

case $step in
    python)
        find_python
        ;;
    venv)
        make_venv "$venv"
        ;;
    deps)
        [ -f "$root/constraints.txt" ] || die "constraints.txt missing (make constraints writes it)"
        pip_install "$venv" "$logs/pip-deps.log" 'Jazzy wheels and Python dependencies' \
            -c "$root/constraints.txt" -r "$root/tools/requirements.in"
        ;;
    interfaces)
        say 'building interfaces/pose_interp_interfaces into the venv (log: build/interfaces/pose_interp_interfaces/build.log)'
        bash "$root/tools/build_interfaces.sh" "$venv" "$root/interfaces/pose_interp_interfaces" \
            "$root/build/interfaces/pose_interp_interfaces" || exit 1
        if tf2_msgs_needs_fallback; then
            say 'no real tf2_msgs in the venv: building the fallback interfaces/tf2_msgs (TFMessage)'
            bash "$root/tools/build_interfaces.sh" "$venv" "$root/interfaces/tf2_msgs" \
                "$root/build/interfaces/tf2_msgs" || exit 1
        else
            say 'tf2_msgs importable: the real package is used, no fallback built'
        fi
        ;;
    project)
        pip_install "$venv" "$logs/pip-project.log" 'pose_interp (editable)' \
            --no-deps --no-build-isolation -e "$root"
        # An editable install leaves out setup.py's data_files. Link them into the venv prefix,
        # as colcon's --symlink-install would, so that ament_index lookups of pose_interp (with
        # AMENT_PREFIX_PATH=$venv) find package.xml, config/ and launch/ of this work tree.
        mkdir -p "$venv/share/ament_index/resource_index/packages" "$venv/share/pose_interp"
        : > "$venv/share/ament_index/resource_index/packages/pose_interp"
        for item in package.xml config launch; do
            ln -sfn "$root/$item" "$venv/share/pose_interp/$item"
        done
        ;;
    check)
        (cd / && clean_env "$venv/bin/python" -c \
            'import rclpy, pose_interp_interfaces.srv, tf2_msgs.msg, pose_interp') \
            > "$logs/check.log" 2>&1 || die 'the venv cannot import rclpy, pose_interp_interfaces.srv, tf2_msgs.msg, pose_interp' "$logs/check.log"
        for script in pose_interp_node pose-interp; do
            [ -x "$venv/bin/$script" ] || die "console script $venv/bin/$script missing"
        done
        touch "$venv/.setup-ok"
        say "ready: $venv ($("$venv/bin/python" -V 2>&1); rclpy, pose_interp_interfaces, tf2_msgs import)"
        ;;
    compat)
        make_venv "$venv"
        [ -f "$root/constraints-compat.txt" ] || die 'constraints-compat.txt missing (make constraints writes it)'
        pip_install "$venv" "$venv/logs/pip-compat.log" 'numpy 1.26.4, scipy 1.11.4, pytest, hypothesis' \
            -c "$root/constraints-compat.txt" -r "$root/tools/requirements-compat.in"
        touch "$venv/.setup-ok"
        ;;
    ext)
        # setup.py builds the C kernels; `pip install -e` (the project step) does the same for
        # .venv. Rebuilt only when a source is newer than the module it makes.
        stale=no
        for src in "$root"/pose_interp/core/_ext/*.[ch] "$root"/pose_interp/ros/_ext/*.[ch] \
                "$root/setup.py"; do
            found=no
            for so in "$root"/pose_interp/core/_ext/_*.so "$root"/pose_interp/ros/_ext/*.so; do
                [ -e "$so" ] || continue
                found=yes
                [ "$src" -nt "$so" ] && stale=yes
            done
            [ $found = no ] && stale=yes
        done
        if [ $stale = yes ]; then
            mkdir -p "$venv/logs"
            say "building the compiled kernels in place (log: ${venv#"$root"/}/logs/build-ext.log)"
            (cd "$root" && "$venv/bin/python" setup.py build_ext --inplace \
                --build-temp "$root/build/ext-temp") > "$venv/logs/build-ext.log" 2>&1 \
                || die 'building pose_interp/core/_ext failed (a C compiler and the Python headers are needed)' "$venv/logs/build-ext.log"
        fi
        ;;
    *)
        die "unknown step '$step' (python, venv, deps, interfaces, project, check, compat, ext)"
        ;;
esac
