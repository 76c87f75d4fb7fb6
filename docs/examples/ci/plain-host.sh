#!/usr/bin/env bash
# A plain Linux host (a lab machine, a robot's computer, a self-hosted runner): vcan where the
# kernel has it, the bench's cfloop otherwise (`--transport auto` picks). Run from the checkout,
# with a Python of 3.11 or newer that has its venv module (PY=python3.12 ./plain-host.sh; on
# Debian and Ubuntu the python3-venv package).
set -euo pipefail
"${PY:-python3}" -m venv .venv
.venv/bin/pip install -e .
if sudo -n modprobe vcan 2>/dev/null; then
    sudo -n .venv/bin/fleet vcan up 4
fi
.venv/bin/fleet test docs/examples/scenarios --transport auto --junit fleet-junit.xml --out runs/test
