"""The lab network (docs/lab.md): certificates from one lab CA, the Zenoh router with
mutual TLS and access control, and what the service and the tools need to join it; the
one inbound command, the signed remote E-stop, and the dead-man (docs/estop.md)."""
