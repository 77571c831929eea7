# One cube of a scene graph: an object to move or a goal to fill (pickgraph/1's entity).
# pose is the cube's centre in the world frame, in metres, and its orientation.

string KIND_OBJECT="object"
string KIND_GOAL="goal"

string id                  # 1-64 characters, unique in its scene graph; empty: no entity
string kind                # KIND_OBJECT or KIND_GOAL; empty means KIND_OBJECT
uint16 type                # the class the policy was trained with (0, 1, ...)
geometry_msgs/Pose pose
bool inferred              # no view showed this cube: inferred from the goal and the moves made
