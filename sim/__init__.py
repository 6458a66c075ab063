"""The simulator: the pybullet world (:mod:`.world`, the only importer of pybullet) and its
driver actor (:mod:`.driver`). It is the one door to the simulated robot and world, so the
same actors could drive a real robot through another driver."""
