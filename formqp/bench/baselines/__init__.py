"""bench/baselines"""
