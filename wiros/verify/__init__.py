"""``wiros verify``: the WiROS paper's verification steps as a tool for bringing up new hardware.

Sections (each rendered only when its inputs are present, else a note says what would enable it):

1. measurement stability of a static pair (:mod:`~wiros.verify.stability`, paper Fig. 5),
2. calibration efficacy per channel and per router reset (:mod:`~wiros.verify.evaluation`, Fig. 7b),
3. bearing accuracy and CPU time per packet for every registered algorithm (Fig. 8a),
4. channel switching along a drive: locked AP and switch downtime (:mod:`~wiros.verify.switches`, Fig. 8b).

API::

    from wiros.verify import load_manifest, runs_from_args, verify, VerifyOptions
    summary = verify(load_manifest("runs.yaml"), load_array("rtac86u_ula"), "out/verify")

Recordings are streamed with bounded memory (:mod:`~wiros.verify.stream`); see docs/verify.md.
"""

from wiros.verify.errors import ManifestError, VerifyError
from wiros.verify.runner import VerifyOptions, verify
from wiros.verify.runs import ROLES, Run, RunSet, load_manifest, runs_from_args
from wiros.verify.stream import iter_recording

__all__ = ["ROLES", "ManifestError", "Run", "RunSet", "VerifyError", "VerifyOptions", "iter_recording",
           "load_manifest", "runs_from_args", "verify"]
