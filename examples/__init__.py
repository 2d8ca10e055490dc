"""The shipped examples: scenarios (``hexapod simulate NAME``, ``hexapod hil NAME``), plans and
studies, installed with the package and read with :mod:`importlib.resources`."""
