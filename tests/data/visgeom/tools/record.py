"""Run the locally built visgeom `calib` on a job folder and record what it prints as facts:
<dir>/visgeom.json (cost, residual count, termination, intrinsics, sequences, globals) and
<dir>/visgeom_stdout.txt (its stdout). Usage: python record.py JOB_DIR [job.json]"""
import json
import os
import re
import subprocess
import sys
from pathlib import Path

CALIB = Path(os.environ.get("VISGEOM_CALIB", "calib"))
COMMIT = "dde780c795bd3ac3b977e13f06c65d245bae4db5"


def parse(text):
    out = {"intrinsics": {}, "sequences": {}, "globals": {}}
    m = re.search(r"Cost:\s*\nInitial\s+(\S+)\s*\nFinal\s+(\S+)", text)
    out["cost_initial"], out["cost_final"] = (float(m.group(1)), float(m.group(2))) if m else (None, None)
    m = re.search(r"Residuals\s+(\d+)\s+(\d+)", text)
    out["n_residuals"] = int(m.group(1)) if m else None
    m = re.search(r"Parameters\s+(\d+)\s+(\d+)", text)
    out["n_parameters"] = int(m.group(1)) if m else None
    m = re.search(r"Termination:\s+(.*)", text)
    out["termination"] = m.group(1).strip() if m else None
    m = re.search(r"Minimizer iterations\s+(\d+)", text)
    out["iterations"] = int(m.group(1)) if m else None
    section, seq = None, None
    for line in text.splitlines():
        if line.startswith("Intrinsic parameters :"):
            section = "intr"
            continue
        if line.startswith("Local extrinsic parameters :"):
            section = "seq"
            continue
        if line.startswith("Global extrinsic parameters :"):
            section = "glob"
            continue
        if section is None or " : " not in line and not line.startswith("Sequence : "):
            continue
        if section == "intr":
            name, vals = line.split(" : ", 1)
            out["intrinsics"][name.strip()] = [float(x) for x in vals.split()]
        elif section == "seq":
            if line.startswith("Sequence : "):
                seq = line.split(" : ", 1)[1].strip()
                out["sequences"][seq] = []
                continue
            _, vals = line.split(" : ", 1)
            out["sequences"][seq].append([float(x) for x in vals.split()])
        elif section == "glob":
            name, vals = line.split(" : ", 1)
            out["globals"][name.strip()] = [float(x) for x in vals.split()]
    return out


def main(folder, job="job.json"):
    folder = Path(folder)
    p = subprocess.run([str(CALIB), job], cwd=folder, capture_output=True, text=True, timeout=1200)
    (folder / "visgeom_stdout.txt").write_text(p.stdout + (("\n--- stderr ---\n" + p.stderr) if p.stderr else ""))
    rec = {"visgeom_commit": COMMIT, "command": f"calib {job}", "exit_code": p.returncode}
    rec.update(parse(p.stdout))
    for f in folder.glob("image_error_*.txt"):
        f.unlink()
    name = "visgeom.json" if job == "job.json" else f"visgeom_{Path(job).stem}.json"
    (folder / name).write_text(json.dumps(rec, indent=1) + "\n")
    print(folder, job, "rc", p.returncode, "cost", rec["cost_final"], rec["termination"])
    return rec


if __name__ == "__main__":
    main(*sys.argv[1:])
