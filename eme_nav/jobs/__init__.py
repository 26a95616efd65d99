"""The long jobs the CLI runs end to end: the demo and the benchmarks (render, train, explore)."""
