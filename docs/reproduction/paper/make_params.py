"""The params file of the paper-budget comparison run (docs/REPRODUCTION.md, "Paper budget").

    python docs/reproduction/paper/make_params.py OUT.json RESULTS.json [RESULTS.json ...]

The paper estimator's Theta per D from the given paper-budget results.json files; the ML
filter's Theta at the same D from the medium run (docs/reproduction/medium), as tuned, before
its photon-budget matching: evaluate matches its G again to the new C-bar of the paper
estimator. A provenance record, not part of the package.
"""

import json
import sys
from pathlib import Path

MEDIUM = Path(__file__).resolve().parents[1] / "medium" / "results.json"


def main(out: str, *results: str) -> None:
    params: dict[str, dict[str, list[float]]] = {"halves": {}, "ml": {}}
    for src in results:
        for row in json.loads(Path(src).read_text())["results"]:
            if row["estimator"] == "halves":
                params["halves"][f"{row['D']:g}"] = row["theta"]
    for row in json.loads(MEDIUM.read_text())["results"]:
        key = f"{row['D']:g}"
        if row["estimator"] == "ml" and key in params["halves"]:
            params["ml"][key] = row["tuning"]["theta_tuned"]
    Path(out).write_text(json.dumps(params, indent=1) + "\n")
    print(f"{out}: halves at D = {', '.join(params['halves'])}; ml at D = "
          f"{', '.join(params['ml'])}")


if __name__ == "__main__":
    if len(sys.argv) < 3:
        sys.exit(__doc__.split("\n\n")[1].strip())
    main(*sys.argv[1:])
