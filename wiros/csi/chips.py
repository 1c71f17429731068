"""The nexmon chip ids (a leaf module: the CLI parsers name the chips without importing the decoder)."""

CHIP_IDS = {0x006A: "4366c0", 0x0065: "43455c0", 0x0001: "4339", 0x0003: "4358", 0xDEAD: "4358"}
CHIPS = ("4366c0", "43455c0", "4339", "4358")
