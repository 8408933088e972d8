"""Task benchmarks behind ``kobo bench``: harnesses that run several layers together."""
