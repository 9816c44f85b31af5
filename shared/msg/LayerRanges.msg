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
