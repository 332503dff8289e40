"""T5.h5: T.h5 without the ringdown's record of packing 105, whose cover
sank 70 um mid-record (a rearrangement) and whose mode fit gives no beta."""
import dataclasses
from jaxgran.calibration import protocol_targets as PT
t = PT.read_protocol_target("T.h5")
e = t.experiments[0]
assert e.protocol.kind == "ringdown" and len(e.records) == 6
exps = [dataclasses.replace(e, records=e.records[:5])] + t.experiments[1:]
PT.write_protocol_target("T5.h5", dataclasses.replace(
    t, experiments=exps, source=t.source + "; ringdown record of seed 105 dropped (drop.py)"))
