# GitHub Actions on an Ubuntu runner: the kernel has SocketCAN, its vcan module is in
# linux-modules-extra. Copy to .github/workflows/fleet.yml and point `fleet test` at your own
# scenario files (docs/examples/scenarios/ here).
name: fleet scenarios
on: [push, pull_request]
permissions:
  contents: read
  checks: write  # the test report's check run (mikepenz/action-junit-report)
jobs:
  scenarios:
    runs-on: ubuntu-24.04
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.12"
      - name: SocketCAN vcan
        run: |
          sudo apt-get update
          sudo apt-get install -y linux-modules-extra-$(uname -r)
          sudo modprobe vcan
      - name: Install consensus-fleet
        run: |
          python -m venv .venv
          .venv/bin/pip install -e .
      - name: vcan links (root); the fleet itself runs as the runner's user
        run: sudo .venv/bin/fleet vcan up 4
      - name: The scenarios against their own [checks]
        run: .venv/bin/fleet test docs/examples/scenarios --transport socketcan --junit fleet-junit.xml --out runs/test
      - name: Test report
        if: always()
        uses: mikepenz/action-junit-report@v5
        with:
          report_paths: fleet-junit.xml
      - name: Run directories (report.json, candump logs, run.mcap)
        if: failure()
        uses: actions/upload-artifact@v4
        with:
          name: fleet-runs
          path: runs/test/
