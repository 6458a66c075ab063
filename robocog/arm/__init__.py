"""The arm: pinocchio kinematics (:mod:`.kinematics`), the free-space grid G_A (:mod:`.grid`,
stored by :mod:`.grid_store`), the visual servo (:mod:`.servo`) and the paper's calibration
experiment (:mod:`.experiment`)."""
