# GitLab CI in a container, where the kernel's modules are out of reach: the fleet on the bench's
# own CAN loopback (cfloop), or on real SocketCAN in the QEMU VM. Copy to .gitlab-ci.yml and
# point `fleet test` at your own scenario files (docs/examples/scenarios/ here).
stages: [test]

default:
  image: python:3.12-bookworm
  before_script:
    - python -m venv .venv
    - .venv/bin/pip install -e .

scenarios:
  stage: test
  script:
    - .venv/bin/fleet test docs/examples/scenarios --transport loopback --junit fleet-junit.xml --out runs/test
  artifacts:
    when: always
    reports:
      junit: fleet-junit.xml
    paths:
      - runs/test/

# The same scenarios on vcan, in a VM with Debian's kernel (software emulation, no KVM needed:
# about 15x slower; lockstep gives the same run at any speed). Needs root in the container (fleet
# vm setup installs QEMU and can-utils with apt, and virtme-ng with pip); the VM's command is
# stopped after 30 minutes.
scenarios-vcan:
  stage: test
  when: manual
  script:
    - .venv/bin/fleet vm setup
    - .venv/bin/fleet vm run --rw runs -- .venv/bin/fleet test docs/examples/scenarios --transport socketcan --junit runs/fleet-junit.xml --out runs/test
  artifacts:
    when: always
    reports:
      junit: runs/fleet-junit.xml
    paths:
      - runs/test/
