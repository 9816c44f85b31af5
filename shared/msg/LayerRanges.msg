# One height layer of perception/layers: what the chair's sensors saw in each polar bin
# around f1 (body frame), for obstacles whose height lies in [z_min, z_max).
# The one definition of these fields; docs/perception.md explains them with pictures.
#
# ranges[i]: the nearest obstacle seen in bin i (m from f1, horizontal), or
#   +inf: nothing seen, and the band was seen from the chair's own outline outwards
#         (seen_from no more than 5 cm beyond the chair): observed and free, out to seen_to;
#   NaN:  nothing seen, and the band next to the chair was not seen: outside every
#         sensor's view, or seen only from seen_from on (nearer is unknown).
#   A finite range does not promise that nothing is nearer than seen_from either.
# The paper's DLAFF modes read +inf and NaN alike, as free.
string name
float32 z_min
float32 z_max
float32[] ranges
# Optional, same length as ranges or empty: how far the floor lies below z = 0 (m, > 0 is
# lower), NaN where the floor was not seen.
float32[] floor_drop
# Optional, same length as ranges or empty (then unknown): the nearest and the farthest
# range from f1 (m) at which some sensor's rays crossed the band in bin i, beyond the
# chair's own outline, each ray only as far as it went before its return; NaN in both =
# the band was not seen at all in that bin. In between, rays stopped by an obstacle
# leave gaps: it is the hull of what was seen. "Seen" means crossed at some height of
# the band: an obstacle filling the band's height there would have been seen, one that
# fills only part of it (a low box under the LIDAR's plane) may not.
float32[] seen_from
float32[] seen_to
# Optional, same length as ranges or empty: the range of the nearest drop edge in bin i
# (floor lower than perception's drop_threshold; m from f1), NaN where none was seen.
# Perception fills it in the lowest layer only (a drop acts at legs level).
float32[] drop_range
# Optional, same length as ranges or empty (then perception keeps no memory of this
# layer, as of the LIDAR's scan layer, or has no fresh odometry pose to place it by):
# the nearest obstacle of this layer that perception remembers in bin i (m from f1),
# NaN = nothing remembered there. The memory holds what the sensors saw, in the odometry
# frame of motor/state, until a sensor sees free space through it, it is older than the
# memory's horizon or farther than its radius (services/perception/memory.py); it is
# updated with this frame first, so what is seen now is remembered too. A bin acts by memory where remembered < ranges or ranges is not
# finite: then the obstacle has left the view (or is hidden); a consumer takes the
# nearer of the two.
float32[] remembered
# Optional, as remembered, in the lowest layer only: the nearest remembered drop edge
# (drop_range of earlier frames, in the odometry frame), NaN = none.
float32[] remembered_drop
