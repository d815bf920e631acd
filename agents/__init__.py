"""The agent process of a distributed run (started as its own OS process: ``cpih agent``)."""
