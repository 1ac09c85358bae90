"""Benchmarks: each file prints the figures of one study (run from the repository root, e.g.
`python -m benchmarks.bench_query RUN`). Not part of the product: nothing in openhype imports them."""
