"""The compatibility folder follows the FMI cross-check rules, and its references agree."""

from __future__ import annotations

import numpy as np
from fmpy import simulate_fmu
from fmpy.cross_check import validate_result
from fmpy.cross_check.validate_vendor_repo import validate_test_fmu
from fmpy.util import read_csv

from rig.plant.cross_check import STOP_TIME, write_cross_check


def test_cross_check_folder_is_valid_and_its_references_agree(plant_fmu2, tmp_path):
    cs, me = write_cross_check(tmp_path)
    assert (cs.parts[-5], me.parts[-5]) == ("cs", "me")
    refs = {}
    for folder, kind in ((cs, "CoSimulation"), (me, "ModelExchange")):
        assert validate_test_fmu(str(folder)) == []
        name = folder.name
        readme = (folder / "README.md").read_text()
        assert all(tool in readme for tool in ("fmpy", "libcosim", "Ecos"))
        ref = refs[kind] = read_csv(folder / f"{name}_ref.csv")
        # a meaningful reference: the robot turns, then falls within the run and lies still
        assert abs(ref["theta"][-1]) > 0.05 and ref["fallen"][-1] and not ref["fallen"][0]
        again = simulate_fmu(
            str(folder / f"{name}.fmu"),
            fmi_type=kind,
            stop_time=STOP_TIME,
            output_interval=1e-3,
            relative_tolerance=1e-6,
            input=read_csv(folder / f"{name}_in.csv"),
            output=["alpha", "x"],
        )
        np.testing.assert_allclose(again["alpha"], ref["alpha"], atol=1e-9)
    # what the cross-check itself asks of an importer: the ME result inside the CS reference's band
    assert validate_result(refs["ModelExchange"], refs["CoSimulation"], 0.0, STOP_TIME) is None
