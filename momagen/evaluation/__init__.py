"""Measuring the generator: the task x level x method experiment grid and the report that turns
its statistics into the paper's tables and figures."""
