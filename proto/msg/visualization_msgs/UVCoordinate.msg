# Texture coordinates of a Marker's points.
float32 u
float32 v
