# An image in a compressed format (jpeg, png, ...); dynav only carries it as a part of a Marker.
std_msgs/Header header

string format

uint8[] data
