# A mesh carried in the message itself.
string filename

uint8[] data
