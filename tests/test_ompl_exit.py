"""The ompl 1.7.0 wheel crashes at interpreter exit unless imported through planners."""
import subprocess
import sys
import textwrap

PLAN = textwrap.dedent("""
    import sys
    import planners
    from ompl import base as ob, geometric as og, util as ou
    ou.RNG.setSeed(1)
    space = ob.RealVectorStateSpace(2)
    bounds = ob.RealVectorBounds(2)
    bounds.setLow(0.0)
    bounds.setHigh(1.0)
    space.setBounds(bounds)
    setup = og.SimpleSetup(space)
    setup.setStateValidityChecker(ob.StateValidityCheckerFn(lambda s: not (0.4 < s[0] < 0.6 and s[1] < 0.8)))
    start, goal = ob.State(space), ob.State(space)
    start[0], start[1], goal[0], goal[1] = 0.1, 0.1, 0.9, 0.1
    setup.setStartAndGoalStates(start, goal)
    setup.setPlanner(og.RRTConnect(setup.getSpaceInformation()))
    solved = setup.solve(5.0)
    print("solved", bool(solved))
    sys.exit(STATUS)
""")


def test_ompl_process_exits_with_its_own_status():
    for status in (0, 3):
        out = subprocess.run([sys.executable, "-c", PLAN.replace("STATUS", str(status))],
                             capture_output=True, text=True, timeout=120)
        assert out.returncode == status, out.stderr[-2000:]
        assert "solved True" in out.stdout


def test_uncaught_exception_still_gives_exit_code_1():
    code = "import planners\nfrom ompl import geometric\nraise SystemExit('boom')"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 1 and "boom" in out.stderr
