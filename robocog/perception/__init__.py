"""What the cameras see: AprilTag detection and pose (:mod:`.tags`), depth refinement of a
tag's plane (:mod:`.tag_depth`), and AprilLoc, the base pose from wall tags (:mod:`.aprilloc`)."""
