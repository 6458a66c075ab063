"""The status/control endpoint and the live page of a run (``--http``): see ``web.server``."""
