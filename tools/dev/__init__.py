"""Developer tooling: mutation testing's stage and report, the Foxglove layout generator, the
console's browser helper."""
