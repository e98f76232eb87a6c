"""Command-line tools: experiments and reports, training, benchmarks."""
