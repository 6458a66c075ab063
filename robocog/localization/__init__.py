"""Localization: CGR on the map's line segments (:mod:`.cgr`, ray casting in :mod:`.raycast`)
and the fusion of its estimate with odometry (:mod:`.fusion`)."""
