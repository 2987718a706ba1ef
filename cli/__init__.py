"""The command line, ``swarm`` (``rangeswarm.cli.main``): the top of the house, above the
core (rangeswarm) and the three processes (agents, channel, viz) it starts and reads."""
