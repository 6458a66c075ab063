"""Maps the robot is given: ROS map_server occupancy grids turned into line maps, and the
spatial index of line segments that keeps every map query local."""
