"""Random-mission campaigns: missions written the way users write them (generate.py), validated and flown through
one function (flight.fly), run on a local process pool or Ray (runner.py), summed up in campaign.json and report.md
(report.py); `--sitl M` also flies M of them on the JSBSim rig (sitl.py).

    python -m sim.campaign --count 1000 --seed 1 --out runs/campaign --duration 120
"""
