"""hil: the bench around firmware and robot_sim, in layers that import one way
(``tests/project/test_architecture.py`` checks it; docs/architecture.md §2.1):

- ``scenario`` — the scenario schema, built-ins, generated fleets, and the configs built from one;
- ``engine`` — the in-process reference engine, metrics, fates, fidelity, reports and plots;
- ``canbus``, ``net``, ``record`` — buses and the CAN listener; hosts, routers and keys; the recording;
- ``gcs`` — the ground-station client;
- ``run`` — the HIL run: processes, supervision, faults, its report;
- ``perf`` — benchmarks, soaks and floods;
- ``vm`` — the QEMU VM for SocketCAN;
- ``cli`` — the ``fleet`` command."""
