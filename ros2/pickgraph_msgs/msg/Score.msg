# The policy's score of one node of the scene graph.

string id
float64 score
