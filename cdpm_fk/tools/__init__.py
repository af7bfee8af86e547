"""Command-line tools: the demo and the simulation study."""
