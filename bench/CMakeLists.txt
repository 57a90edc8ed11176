# Benchmark runners (Google Benchmark); see bench/README.md for how to run and read them.
