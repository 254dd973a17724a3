"""Python code generated from ``protocol/proto`` by
``python -m activeteleop.protocol.regenerate`` (``make proto``). Do not edit: regenerate.

``messages_pb2`` holds every message of the ``activeteleop.v1`` package."""
