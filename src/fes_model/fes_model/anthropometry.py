"""Segment parameters scaled from body mass and height (Winter 2009, after Dempster 1955).

Winter, D. A. (2009) Biomechanics and Motor Control of Human Movement, 4th ed., Table 4.1:
segment mass / body mass, segment length / height, centre of mass from the proximal joint /
segment length and radius of gyration about the centre of mass / segment length.
The shank-foot segment is Winter's 'leg' (foot and shank, knee to medial malleolus).
"""

from fes_model.profile import Segment

# name: (mass fraction, length / height, COM from proximal / length, r_gyration COM / length)
WINTER_TABLE = {
    'thigh': (0.100, 0.245, 0.433, 0.323),
    'shank_foot': (0.061, 0.246, 0.606, 0.416),
}


def winter_segment(segment_name, body_mass_kg, height_m) -> Segment:
    """Return the Winter-table :class:`Segment` for a body of the given mass and height."""
    try:
        mass_fraction, length_fraction, com_fraction, gyration_fraction = (
            WINTER_TABLE[segment_name])
    except KeyError:
        raise ValueError(f'unknown segment {segment_name!r}; known: '
                         + ', '.join(WINTER_TABLE)) from None
    mass = mass_fraction * body_mass_kg
    length = length_fraction * height_m
    return Segment(mass_kg=mass, length_m=length, com_from_proximal_m=com_fraction * length,
                   inertia_com_kg_m2=mass * (gyration_fraction * length) ** 2)
