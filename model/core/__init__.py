"""The physics core: inputs, scales and the tables of §2-3 (modes, added mass, stiffness, wet
and dry modes). Nothing here knows time."""
