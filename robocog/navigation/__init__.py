"""Base navigation: free space G_B (PRM, :mod:`.freespace`, stored by :mod:`.roadmap_store`),
RRT between islands (:mod:`.rrt`), graph planning (:mod:`.planner`), the elastic band
(:mod:`.band`), path following by the paper's eq. 1 (:mod:`.controller`, :mod:`.route`)."""
