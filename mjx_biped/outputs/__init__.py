"""What is made from finished runs: analysis and figures, gait renders, scores of saved
genomes, robustness (fall rates) and benchmarks."""
