"""Operator-facing and developer tools: experiments, benchmarks, plots."""
