"""Opens a treesph HDF5 snapshot with h5py, yt, pynbody and swiftsimio and prints the ranges of
density, smoothing length and specific internal energy each of them reads, next to the ranges
treesph itself held (treesph_ranges.json, written by the interop_snapshot example), all in
code units, plus the CGS conversion each tool applies and how it recognised the file.

    cargo run --release --example interop_snapshot -- validation/interop/scene.json runs/interop
    python3 validation/interop/check.py runs/interop > validation/interop/output.txt

Needs: pip install h5py yt pynbody swiftsimio (checking only; treesph itself needs no Python).
"""

import glob
import json
import os
import sys
import warnings

import numpy as np

warnings.simplefilter("ignore")

FIELDS = ("density", "smoothing_length", "internal_energy")
DATASETS = {"density": "Density", "smoothing_length": "SmoothingLength", "internal_energy": "InternalEnergy"}


def span(values):
    values = np.asarray(values, dtype=np.float64)
    return float(values.min()), float(values.max())


def main(run_dir):
    snapshot = sorted(glob.glob(os.path.join(run_dir, "snapshot_*.hdf5")))[-1]
    own = json.load(open(os.path.join(run_dir, "treesph_ranges.json")))
    rows = {"treesph (in memory)": {f: tuple(own[f]) for f in FIELDS}}
    notes = {}

    import h5py

    with h5py.File(snapshot, "r") as f:
        gas = f["PartType0"]
        rows["h5py " + h5py.__version__] = {f: span(gas[DATASETS[f]][...]) for f in FIELDS}
        layout = {name: (gas[name].chunks, gas[name].compression) for name in DATASETS.values()}
        notes["h5py"] = f"chunks and filters through libhdf5 {h5py.version.hdf5_version}: {layout}"
        units = {k: float(np.ravel(v)[0]) for k, v in f["Units"].attrs.items()}
        time = float(np.ravel(f["Header"].attrs["Time"])[0])
        box = f["Header"].attrs["BoxSize"]

    import yt

    yt.set_log_level(50)
    # yt's GADGET frontend takes units from its caller (GADGET keeps them in the parameter file),
    # and an open-space run has no box: both are passed from the file's own metadata.
    unit_base = {
        "UnitLength_in_cm": units["Unit length in cgs (U_L)"],
        "UnitMass_in_g": units["Unit mass in cgs (U_M)"],
        "UnitVelocity_in_cm_per_s": units["Unit length in cgs (U_L)"] / units["Unit time in cgs (U_t)"],
    }
    with h5py.File(snapshot, "r") as f:
        x = f["PartType0/Coordinates"][...]
        h = f["PartType0/SmoothingLength"][...]
    edge = float(np.abs(x).max() + h.max())
    ds = yt.load(snapshot, unit_base=unit_base, bounding_box=[[-edge, edge]] * 3)
    ad = ds.all_data()
    rows["yt " + yt.__version__] = {
        f: span(ad["PartType0", DATASETS[f]].v) for f in FIELDS
    }
    rho_cgs = ad["PartType0", "Density"].in_cgs()
    notes["yt"] = (
        f"{type(ds).__name__}; time {ds.current_time.in_cgs():.4e}; "
        f"density in CGS {float(rho_cgs.min()):.4e} .. {float(rho_cgs.max()):.4e} g/cm^3"
    )

    import pynbody

    s = pynbody.load(snapshot)
    rows["pynbody " + pynbody.__version__] = {
        f: span(s.gas[DATASETS[f]].view(np.ndarray)) for f in FIELDS
    }
    notes["pynbody"] = (
        f"{type(s).__name__} (the /Policy group marks the SWIFT layout); units "
        f"{s.gas['Density'].units}, {s.gas['SmoothingLength'].units}, {s.gas['InternalEnergy'].units}; "
        f"time {s.properties['time']}; its own aliases rho and smooth are its own SPH estimates "
        f"(its SWIFT name map expects Densities and SmoothingLengths)"
    )

    import swiftsimio

    d = swiftsimio.load(snapshot)
    rows["swiftsimio " + swiftsimio.__version__] = {f: span(getattr(d.gas, f).to_value()) for f in FIELDS}
    notes["swiftsimio"] = (
        f"units {d.gas.density.units}, {d.gas.smoothing_length.units}, {d.gas.internal_energy.units}; "
        f"time {d.metadata.time}; density in CGS {float(d.gas.density.to('g/cm**3').min()):.4e} .. "
        f"{float(d.gas.density.to('g/cm**3').max()):.4e} g/cm^3"
    )

    print(f"snapshot: {os.path.basename(snapshot)}, t = {time} (code units), {own['particles']} gas particles, BoxSize {box}")
    print(f"units in the file: {units}")
    print()
    print("| reader | density min | density max | h min | h max | u min | u max | equal to treesph's |")
    print("|---|---|---|---|---|---|---|---|")
    reference = rows["treesph (in memory)"]
    for name, r in rows.items():
        # float32 fields: equality to the f32 rounding of treesph's f64 values.
        same = all(
            np.float32(r[f][k]) == np.float32(reference[f][k]) for f in FIELDS for k in (0, 1)
        )
        cells = " | ".join(f"{r[f][k]:.6e}" for f in FIELDS for k in (0, 1))
        print(f"| {name} | {cells} | {'yes' if same else 'NO'} |")
    print()
    for name, note in notes.items():
        print(f"- {name}: {note}")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "runs/interop")
