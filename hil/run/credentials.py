"""A run's credentials: a fresh CA with every robot's (and router's) zenoh certificate (hil.net.keys;
the CA's own key is never written), and each robot's MAVLink signing passphrase, in RUN/keys."""

from __future__ import annotations

from pathlib import Path

from firmware.io.zenoh_security import router_name
from hil.net import keys
from hil.net.hosts import Host, HostNetwork
from hil.net.wiring import zenoh_proto


class RunCredentials:
    def __init__(self, out: Path, fleet: str, ids: list[int], insecure: bool) -> None:
        self.out, self.fleet, self.ids = out, fleet, ids
        self.insecure = insecure  # plain zenoh: no certificates, no access control (said in the report)
        self.keys: keys.FleetKeys | None = None
        self.passphrases: dict[int, Path] = {}  # each robot's MAVLink signing passphrase file

    def make(self, signing_secret_file: str | None, net: HostNetwork | None) -> None:
        """The passphrases (with a fleet secret) and, unless insecure, the CA and certificates;
        on several hosts each router's certificate names its addresses."""
        if signing_secret_file is not None:
            (self.out / "keys").mkdir(mode=0o700, exist_ok=True)
            secret = Path(signing_secret_file).read_text().strip()
            self.passphrases = keys.write_passphrases(self.out / "keys", secret, self.ids)
        if self.insecure:
            return
        routers = {} if net is None else {h.index: ["127.0.0.1", h.radio_addr] for h in net.hosts}
        self.keys = keys.make(self.out / "keys", self.fleet, self.ids, router_addresses=routers)

    @property
    def proto(self) -> str:
        """zenoh's transport for every link of the run."""
        return zenoh_proto(self.insecure)

    def router_args(self, h: Host, net: HostNetwork) -> list[str]:
        """hil.net.zenoh_router's TLS and access-control arguments for host h's router."""
        if self.keys is None:
            return []
        mine = self.keys.routers[h.index]
        return [f"--fleet={self.fleet}", f"--name={router_name(h.index)}", f"--tls-ca={self.keys.ca}",
                f"--tls-cert={mine.cert}", f"--tls-key={mine.key}", *(f"--robot={r}" for r in self.ids),
                *(f"--router={router_name(o.index)}" for o in net.hosts if o is not h)]  # fmt: skip
