#!/bin/sh
# Train the four IOL models in two background chains (2 processes share the 2 cores):
#   A: iol_t10 -> iol_t30 (fine-tuned from iol_t10)      B: il_t30 -> ol_t30
# Rerunning resumes every run from its last checkpoint.  Logs: experiments/iol/runs/<name>.out
cd "$(dirname "$0")/../.." || exit 1
PY=${PY:-/work/venv/bin/python}
run() { $PY -m fishjax.iol.train --config experiments/iol/$1.py --workdir experiments/iol/runs/$1 > experiments/iol/runs/$1.out 2>&1; }
(run iol_t10 && run iol_t30) &
(run il_t30 && run ol_t30) &
wait
