"""The orchestrator of a distributed run: router and process launching, supervision, results.

It never imports :mod:`agents`; agents are started as separate processes.
"""
