"""The fleet's networks beyond one bus: hosts as network namespaces with veth links and bridges
(``hosts``), their zenoh routers (``zenoh_router``), the MAVLink relay between them
(``udp_relay``), and the credentials every run and real fleet needs (``keys``: the CA,
certificates, MAVLink passphrases)."""
