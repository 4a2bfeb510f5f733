"""The solver comparison report and the benchmarks' layer. The library never imports it."""
