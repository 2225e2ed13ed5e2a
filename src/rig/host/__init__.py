"""The host's runtime: the bus, the client of the conditioner, the 1 ms cycle and its pacing,
the interlocks, and the run that wires them (docs/architecture.md, "The host")."""
