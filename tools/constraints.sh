#!/usr/bin/env bash
# `make constraints`: resolve tools/requirements*.in from scratch in throwaway venvs and rewrite
# constraints.txt and constraints-compat.txt with the exact versions pip chose. Commit the result;
# `make setup` installs exactly those pins on every machine.
set -euo pipefail

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
work=$root/build/constraints
export PIP_DISABLE_PIP_VERSION_CHECK=1
py=$(bash "$root/tools/setup.sh" python)

resolve() {
    local requirements=$1 output=$2 venv=$work/$3 log=$work/$3.log
    rm -rf "$venv"
    mkdir -p "$work"
    echo "constraints: resolving ${requirements#"$root"/} with $py (log: ${log#"$root"/})"
    "$py" -m venv "$venv"
    if ! "$venv/bin/python" -m pip install -r "$requirements" > "$log" 2>&1; then
        echo "error: constraints: pip could not resolve ${requirements#"$root"/}; see $log" >&2
        tail -n 25 "$log" | sed 's/^/    /' >&2
        exit 1
    fi
    {
        echo "# Exact pins for ${requirements#"$root"/}, written by \`make constraints\` (tools/constraints.sh)"
        echo "# from a fresh resolve on $("$venv/bin/python" -V 2>&1), $(uname -m). Do not edit by hand."
        "$venv/bin/python" "$root/tools/freeze.py"
    } > "$output.tmp"
    mv "$output.tmp" "$output"
    echo "constraints: wrote ${output#"$root"/} ($(grep -vc '^#' "$output") pins)"
    rm -rf "$venv"
}

resolve "$root/tools/requirements.in" "$root/constraints.txt" main
resolve "$root/tools/requirements-compat.in" "$root/constraints-compat.txt" compat
