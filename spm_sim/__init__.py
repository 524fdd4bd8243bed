"""Structure-preserving grid simulator (numerics carry no ROS import)."""
