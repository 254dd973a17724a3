"""Hosts: network namespaces, the two-host demo and its probe, the certificates (`activeteleop
pki`)."""
