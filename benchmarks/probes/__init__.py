"""Research probes, the browser driver and the synthetic inputs that the benchmarks and tests share; no product
code uses them."""
