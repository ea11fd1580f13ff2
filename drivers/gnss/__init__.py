"""GNSS receiver drivers: u-blox UBX, Ashtech, the GPS LNAV subframe decoder and RINEX files."""
