"""Research probes and the browser driver that the benchmarks and tests share; no product code uses them."""
