# Sourced by the scripts that need a Python venv (marl-eval-test.sh, tensorboard-test.sh).
# make_venv DIR: a fresh venv in DIR; installs Debian's python3-venv first when python3 lacks it.
make_venv() {
    local venv="$1"
    if ! python3 -m venv "$venv" 2>/dev/null; then
        # Debian's python3 keeps venv in its own package.
        local sudo="sudo"
        if [[ $(id -u) -eq 0 ]]; then sudo=""; fi
        $sudo apt-get update -qq
        DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq python3-venv >/dev/null
        rm -rf "$venv"
        python3 -m venv "$venv"
    fi
}
