# The cubes of one instant; the service derives stacks and occupancy from their poses.

std_msgs/Header header     # stamp: the instant shown; frame_id: the world frame
Entity[] entities          # at most 256
float64 cube_edge_m        # the edge of every cube in metres; 0: the service's cell decides
