# Benchmarks print figures; they never assert timings. Commands and results: docs/performance.md.
