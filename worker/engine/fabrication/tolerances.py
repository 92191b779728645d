"""Defaults and tolerances of the fabrication package, in one named place.

Lengths in mm. The defaults describe a mold for a desktop resin or FDM printer: walls thick enough not
to flex under injection pressure, a clearance a printer can hold, a port wide enough for a syringe.
"""

from __future__ import annotations

DEFAULT_PARTS = 6  # outer parts (the paper's mold: one core and six outer parts)
WALL_MM = 8.0  # mold block margin around the skin
CLEARANCE_MM = 0.3  # gap between a registration pin and its hole
DRAFT_TOLERANCE_DEG = 1.0  # a cavity face may oppose its part's pull by at most this
SIDE_TILT_DEG = 60.0  # angle of the side parts' pull directions from the front axis
PORT_DIAMETER_MM = 6.0  # injection port (at the lowest point of the cavity)
VENT_DIAMETER_MM = 2.0  # vents (one at every high point of the cavity as poured)
# A high point of the cavity whose pocket of air is shallower than this gets no vent (vents.py): a bubble
# that thin leaves a blemish below what the skin's surface shows.
VENT_MIN_PROMINENCE_MM = 0.5
VENT_TILTS_DEG = (15.0, 30.0, 45.0, 60.0)  # a vent leans this far from up where straight up meets the skin
# The port and vents start this far inside the cavity, so that each opens onto it over a disc, not a point;
# less than the thinnest skin (about 1 mm), so a channel never reaches through the silicone.
CHANNEL_SINK_MM = 0.5
CHANNEL_SAMPLE_MM = 0.25  # a channel's axis is checked free of parts at points this far apart
KEY_RADIUS_MM = 3.0  # base radius of a conical registration pin
KEY_LENGTH_MM = 6.0  # pin length (half in each part)
KEY_DRAFT_DEG = 10.0  # taper of the pins so they release along the pull direction

VOLUME_RELATIVE_TOLERANCE = 1e-3  # parts + cavity must reassemble the block to this
SILICONE_RELATIVE_TOLERANCE = 1e-3  # the cast's volume vs the skin's (tets): measured 4e-6 on the demo skin
# What the assembled parts leave (block - parts - channels and key gaps) against the cavity, and the parts'
# overlap, relative to the cavity's volume (validate.py): the Booleans' rounding is far below it.
CAVITY_RELATIVE_TOLERANCE = 1e-6
RAY_OFFSET_MM = 1e-3  # rays start this far off the surface they leave
ON_SURFACE_MM = 1e-7  # a part's vertex this close to another part's surface lies on it
MAX_RAYS_PER_PART = 20000  # global (line-of-sight) demolding test samples per part
# Cavity faces below this area (a 0.05 mm square, under a printer's resolution) are not judged.
SLIVER_AREA_MM2 = 2.5e-3
SLIVER_VOLUME_MM3 = 1e-3  # pieces of a part smaller than this are Boolean debris, dropped
SHEET_THICKNESS_MM = 1e-3  # a part thinner than this behind a cavity face is a Boolean sheet
# Swept faces along the front patch's outline must face the front by at least this (see mold.py).
OUTLINE_MIN_FACING_DEG = 10.0
SHELF_MARGIN_MM = 1.0  # the shelf lies this far behind the skin's rearmost point
# The shelf's wall stands this far inside the swept patch's outline, so that no cutting solid shares a
# face with another or with the skin there (coincident faces leave Boolean flaps): far above Boolean
# precision, below a printer's resolution. 0.02-0.2 mm give the same clean parts on the test skins.
OUTLINE_INSET_MM = 0.05
# Where the tet mesh's boundary touches itself (a slit closed by the mesher), each sheet's copy of the
# shared nodes moves this far into its own side: far above Boolean precision, far below a printer's.
PINCH_OPEN_MM = 0.01
# Radius of the void opened around an edge where a part touches itself (mold._relieve_pinches): wide
# enough to separate the two lobes at float32 precision, far below what silicone fills or a printer makes.
PINCH_RELIEF_MM = 0.05
# Peeling the skin off the core (peel.py). The default elongation at break is a conservative figure for
# soft casting silicones: the shared tensile-to-failure curves (SRMD, strain from the crosshead) end at
# 5.1-18.2 for Ecoflex, Dragon Skin, Mold Star, PlatSil, Body Double, SortaClear, 3.3 for WAGNERSIL 20 NF,
# 1.9 for RTV615; the paper's GI-245 is not among them. Set it to the silicone cast (MoldParameters).
ELONGATION_AT_BREAK = 3.0  # engineering strain at break (3.0 = 300 %)
PEEL_SAFETY_FACTOR = 2.0  # a region peels when its strain is at most elongation / this
# Undercut regions of the core smaller than this are not judged (mesh noise; the skin flexes over them).
PEEL_MIN_AREA_MM2 = 1.0
# Islands of at most this many faces inside an undercut region join it (a face that opposes the pull a hair
# less than its neighbours would read as a closed lip round a neck of the core): a neck is many faces round.
PEEL_PINHOLE_FACES = 4
# Splitting the core where the peel fails (core_split.py): a piece's pull is the region's mean normal or
# tilted from it by one of these, at this many azimuths.
CORE_SPLIT_TILTS_DEG = (15.0, 30.0, 45.0, 60.0)
CORE_SPLIT_AZIMUTHS = 8
# The cutting sweep starts this far inside the skin, so that it cuts the core's faces across (a base on
# the skin's faces would coincide with them); the strips it leaves on neighbouring skin faces are about
# this wide, so their area stays under SLIVER_AREA_MM2 for edges under 2.5 mm: not judged, not printable.
CORE_SPLIT_SINK_MM = 1e-3
CORE_SPLIT_MAX_PIECES = 12  # cuts tried per mold (each takes one failing region, or part of one)
# A core piece's registration pin (core_split.seat_pieces), largest first; its length is twice the radius.
# Pieces are small (the nose pockets' are 0.5 cm³ on the demo face); at 1.6 mm the pin's tip (tapered by
# KEY_DRAFT_DEG) is still 2 mm across, the thinnest wall a part may have (MIN_WALL_MM).
CORE_PIECE_KEY_RADII_MM = (3.0, 2.25, 1.6)
# Merging a refined region into the whole skin (refined.py): a coarse inner vertex moves along its normal
# onto the refined inner side when that is at most this far (the design changes thickness by a few mm;
# farther is another part of the surface).
REFINED_MAX_OFFSET_MM = 5.0
# The scan on the face side of a designed skin (scan_face.py). A scan vertex's projection onto the designed
# inner side counts when it lies no deeper than the head under it plus this: the design never thickens
# the skin, and the tet mesh's inner side lies within the mesher's envelope of the head (its Hausdorff
# figures: up to 3 mm).
SCAN_FACE_ENVELOPE_MM = 5.0
# A filled inner vertex this close to the designed inner side is put on it: past the border of that side
# the smoothed normals tilt out of it (1 mm at the 60° border of the 5 mm test cap); farther ones lie
# where it was trimmed at the openings, and piled onto its edge they fold the inner side over.
SCAN_FACE_SNAP_MM = 2.0
# Rounds of "fill in the move (or the thickness) where the projection failed, then give up the projected
# vertices of every inner triangle that folded over".
SCAN_FACE_FILL_ROUNDS = 8
# Walls (walls.py): no part may be thinner than this anywhere (a printed resin or FDM wall under 2 mm
# breaks when the mold is clamped and pulled apart).
MIN_WALL_MM = 2.0
# A ray into the part leaving through a face turned this far or more from head-on against the probed one
# crosses a corner, not a wall: right-angled edges are corners, wedges sharper than 45° are walls.
WALL_OPPOSITE_DEG = 45.0
MAX_WALL_PROBES = 20000  # faces probed per part (at random, seeded) when it has more
# Walls are read up to this many times the minimum (walls.py: rays are segments of that length).
WALL_REACH_FACTOR = 5.0
# A port whose axis is this close to a parting plane is on it (vents.py); farther, and nearer than its
# radius plus the minimum wall, it moves onto it.
CHANNEL_ON_PLANE_MM = 0.05
# ... unless the cavity's floor on the plane is higher than the lowest point by more than this: the port
# then opens at most this far above the bottom (the dip below fills first as the silicone runs down).
PORT_MAX_RISE_MM = 1.0
