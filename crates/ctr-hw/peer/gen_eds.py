"""Writes epos4_subset.eds: the EPOS4 object subset used by the ctr-hw peer tests.

Written by the project from the public facts in the hardware reference notes (types, access, defaults); it is not
a copy of maxon's EDS. Run `python3 gen_eds.py` after changing the table; the output is committed.
"""
import os

U8, I8, U16, I16, U32, I32, U64, STR, DOMAIN = 0x5, 0x2, 0x6, 0x3, 0x7, 0x4, 0x1B, 0x9, 0xF

# (index, name, [(sub, name, type, access, default, pdo)]) ; sub None = plain VAR
OBJECTS = [
    (0x1000, "Device type", [(None, "Device type", U32, "ro", "0x00020192", 0)]),
    (0x1001, "Error register", [(None, "Error register", U8, "ro", "0", 1)]),
    (0x1005, "COB-ID SYNC", [(None, "COB-ID SYNC", U32, "const", "0x80", 0)]),
    (0x1008, "Manufacturer device name", [(None, "Manufacturer device name", STR, "const", "EPOS4 stand-in (python-canopen LocalNode)", 0)]),
    (0x1010, "Store parameters", [(0, "Highest sub-index", U8, "const", "1", 0), (1, "Save all parameters", U32, "rw", "1", 0)]),
    (0x1014, "COB-ID EMCY", [(None, "COB-ID EMCY", U32, "ro", "$NODEID+0x80", 0)]),
    (0x1016, "Consumer heartbeat time", [(0, "Highest sub-index", U8, "const", "2", 0), (1, "Consumer heartbeat time 1", U32, "rw", "0", 0), (2, "Consumer heartbeat time 2", U32, "rw", "0", 0)]),
    (0x1017, "Producer heartbeat time", [(None, "Producer heartbeat time", U16, "rw", "0", 0)]),
    (0x1018, "Identity", [(0, "Highest sub-index", U8, "const", "4", 0), (1, "Vendor-ID", U32, "ro", "0xFB", 0), (2, "Product code", U32, "ro", "0x60500000", 0), (3, "Revision number", U32, "ro", "0x01700000", 0), (4, "Serial number", U32, "ro", "$NODEID+0x1000", 0)]),
    (0x1F50, "Program data", [(0, "Highest sub-index", U8, "const", "1", 0), (1, "Program data 1", DOMAIN, "rw", "", 0)]),
    (0x2100, "Extended serial number", [(0, "Highest sub-index", U8, "const", "1", 0), (1, "Serial number complete", U64, "ro", "0x0123456789ABCDEF", 0)]),
    (0x3000, "Axis configuration", [(0, "Highest sub-index", U8, "const", "6", 0), (5, "Main sensor resolution", U32, "ro", "4096", 0)]),
    (0x30B0, "Home position", [(None, "Home position", I32, "rw", "0", 0)]),
    (0x6007, "Abort connection option code", [(None, "Abort connection option code", I16, "rw", "3", 0)]),
    (0x603F, "Error code", [(None, "Error code", U16, "ro", "0", 1)]),
    (0x6040, "Controlword", [(None, "Controlword", U16, "rww", "0", 1)]),
    (0x6041, "Statusword", [(None, "Statusword", U16, "ro", "0", 1)]),
    (0x605A, "Quick stop option code", [(None, "Quick stop option code", I16, "rw", "6", 0)]),
    (0x6060, "Modes of operation", [(None, "Modes of operation", I8, "rww", "1", 1)]),
    (0x6061, "Modes of operation display", [(None, "Modes of operation display", I8, "ro", "1", 1)]),
    (0x6064, "Position actual value", [(None, "Position actual value", I32, "ro", "0", 1)]),
    (0x6065, "Following error window", [(None, "Following error window", U32, "rw", "2000", 0)]),
    (0x606C, "Velocity actual value", [(None, "Velocity actual value", I32, "ro", "0", 1)]),
    (0x607A, "Target position", [(None, "Target position", I32, "rww", "0", 1)]),
    (0x607D, "Software position limit", [(0, "Highest sub-index", U8, "const", "2", 0), (1, "Min position limit", I32, "rw", "0", 0), (2, "Max position limit", I32, "rw", "0", 0)]),
    (0x607F, "Max profile velocity", [(None, "Max profile velocity", U32, "rw", "50000", 0)]),
    (0x6081, "Profile velocity", [(None, "Profile velocity", U32, "rw", "1000", 1)]),
    (0x6083, "Profile acceleration", [(None, "Profile acceleration", U32, "rw", "10000", 1)]),
    (0x6084, "Profile deceleration", [(None, "Profile deceleration", U32, "rw", "10000", 1)]),
    (0x6085, "Quick stop deceleration", [(None, "Quick stop deceleration", U32, "rw", "10000", 0)]),
    (0x6098, "Homing method", [(None, "Homing method", I8, "rw", "7", 0)]),
    (0x60C2, "Interpolation time period", [(0, "Highest sub-index", U8, "const", "2", 0), (1, "Interpolation time period value", U8, "rw", "0", 0), (2, "Interpolation time index", I8, "rw", "-3", 0)]),
    (0x60F4, "Following error actual value", [(None, "Following error actual value", I32, "ro", "0", 1)]),
    (0x6502, "Supported drive modes", [(None, "Supported drive modes", U32, "ro", "0x000003A5", 0)]),
]

RPDO_MAPS = [[0x60400010], [0x60400010, 0x60600008], [0x60400010, 0x607A0020], [0x60400010, 0x60FF0020]]
TPDO_MAPS = [[0x60410010], [0x60410010, 0x60610008], [0x60410010, 0x60640020], [0x60410010, 0x606C0020]]
for p in range(4):
    rcob = f"$NODEID+0x{0x200 + 0x100 * p:X}" if p == 0 else f"$NODEID+0x{0x80000000 + 0x200 + 0x100 * p:X}"
    tcob = f"$NODEID+0x{0x40000180 + 0x100 * p:X}" if p == 0 else f"$NODEID+0x{0xC0000180 + 0x100 * p:X}"
    OBJECTS.append((0x1400 + p, f"Receive PDO {p + 1} parameter", [(0, "Highest sub-index", U8, "const", "2", 0), (1, "COB-ID used by RxPDO", U32, "rw", rcob, 0), (2, "Transmission type", U8, "rw", "255", 0)]))
    OBJECTS.append((0x1800 + p, f"Transmit PDO {p + 1} parameter", [(0, "Highest sub-index", U8, "const", "3", 0), (1, "COB-ID used by TxPDO", U32, "rw", tcob, 0), (2, "Transmission type", U8, "rw", "255", 0), (3, "Inhibit time", U16, "rw", "10", 0)]))
    for base, maps, kind in ((0x1600, RPDO_MAPS, "Receive"), (0x1A00, TPDO_MAPS, "Transmit")):
        m = maps[p]
        subs = [(0, "Number of mapped objects", U8, "rw", str(len(m)), 0)]
        for s in range(1, 9):
            v = m[s - 1] if s <= len(m) else 0
            subs.append((s, f"Mapped object {s}", U32, "rw", f"0x{v:08X}", 0))
        OBJECTS.append((base + p, f"{kind} PDO {p + 1} mapping", subs))
OBJECTS.append((0x60FF, "Target velocity", [(None, "Target velocity", I32, "rww", "0", 1)]))
OBJECTS.sort(key=lambda o: o[0])


def main():
    out = ["; EPOS4 subset for the ctr-hw peer tests. Generated by gen_eds.py (written by the project).",
           "[FileInfo]", "FileName=epos4_subset.eds", "FileVersion=1", "FileRevision=0", "EDSVersion=4.0",
           "Description=EPOS4 object subset (ctr-hw tests)", "",
           "[DeviceInfo]", "VendorName=ctr-hw test stand-in", "VendorNumber=0xFB", "ProductName=EPOS4 subset",
           "ProductNumber=0x60500000", "BaudRate_1000=1", "SimpleBootUpMaster=0", "SimpleBootUpSlave=1",
           "Granularity=8", "NrOfRXPDO=4", "NrOfTXPDO=4", "LSS_Supported=0", ""]
    mandatory = [o for o in OBJECTS if o[0] in (0x1000, 0x1001, 0x1018)]
    optional = [o for o in OBJECTS if o[0] < 0x2000 and o not in mandatory]
    manuf = [o for o in OBJECTS if 0x2000 <= o[0] < 0x6000]
    profile = [o for o in OBJECTS if o[0] >= 0x6000]
    for title, group in (("MandatoryObjects", mandatory), ("OptionalObjects", optional + profile), ("ManufacturerObjects", manuf)):
        out.append(f"[{title}]")
        out.append(f"SupportedObjects={len(group)}")
        for i, o in enumerate(group, 1):
            out.append(f"{i}=0x{o[0]:04X}")
        out.append("")
    for index, name, subs in OBJECTS:
        if subs[0][0] is None:
            _, _, t, acc, default, pdo = subs[0]
            out += [f"[{index:04X}]", f"ParameterName={name}", "ObjectType=0x7", f"DataType=0x{t:04X}",
                    f"AccessType={acc}", f"DefaultValue={default}", f"PDOMapping={pdo}", ""]
            continue
        out += [f"[{index:04X}]", f"ParameterName={name}", "ObjectType=0x9", f"SubNumber={len(subs)}", ""]
        for sub, sname, t, acc, default, pdo in subs:
            out += [f"[{index:04X}sub{sub:X}]", f"ParameterName={sname}", "ObjectType=0x7", f"DataType=0x{t:04X}",
                    f"AccessType={acc}", f"DefaultValue={default}", f"PDOMapping={pdo}", ""]
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "epos4_subset.eds")
    with open(path, "w") as f:
        f.write("\n".join(out))


if __name__ == "__main__":
    main()
