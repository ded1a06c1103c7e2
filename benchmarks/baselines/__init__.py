"""Re-implementations of other stacks' training loops that the benchmarks time qjax against."""
