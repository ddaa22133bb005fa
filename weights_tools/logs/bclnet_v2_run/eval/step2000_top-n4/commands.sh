#!/bin/sh
# usage: run_eval.sh WEIGHTS OUTDIR
W=$1; O=$2; mkdir -p $O; cd /work/wt-run4
export PATH=/work/venv/bin:$PATH OMP_NUM_THREADS=1
date > $O/times.txt
bclfilter bench --suite synthetic-v1 --methods default --max-iters 10000 --threads 1 --weights $W --markdown $O/synthetic-v1_default.md > $O/synth.out 2>&1; date >> $O/times.txt
bclfilter bench --suite rendered-v1 --methods default --max-iters 10000 --threads 1 --weights $W --markdown $O/rendered-v1_default.md > $O/rend.out 2>&1; date >> $O/times.txt
BCLFILTER_WEIGHTS=$W python benchmarks/strecha_estimation.py --gaps 2,3,4 --match nn --methods default --json $O/strecha_gaps234_nn.json > $O/s1.out 2>&1; date >> $O/times.txt
BCLFILTER_WEIGHTS=$W python benchmarks/strecha_estimation.py --gaps 2,3,4 --match ratio --methods default,default-kp --json $O/strecha_gaps234_ratio.json > $O/s2.out 2>&1; date >> $O/times.txt
BCLFILTER_WEIGHTS=$W python benchmarks/strecha_estimation.py --gaps 5,6 --match nn --methods default,default-kp --json $O/strecha_gaps56_nn.json > $O/s3.out 2>&1; date >> $O/times.txt
BCLFILTER_WEIGHTS=$W python benchmarks/strecha_estimation.py --gaps 2,3,4 --match nn --methods default-kp --json $O/strecha_gaps234_nn_kp.json > $O/s4.out 2>&1; date >> $O/times.txt
echo done >> $O/times.txt
