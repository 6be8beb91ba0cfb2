"""A test family whose forced pedestrian total can come out short."""


def parting_rows():
    """crowd_parting's front rows and their 'near' partners alone: with no group after the
    partners, a forced total comes out short whenever a front pedestrian does not yield."""
    from scenarios.catalogue import FAMILIES_DIR
    from scenarios.schema import parse_family, read_toml

    d = read_toml(FAMILIES_DIR / "crowd_parting.toml")
    d["pedestrians"] = d["pedestrians"][:4]
    return parse_family(d, "test", "parting_rows")
