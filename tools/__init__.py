"""Off-board tools: the legged-mcl CLI, experiments, benchmarks."""
