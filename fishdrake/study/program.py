"""One nonlinear program of the study: minimize S_sum, or maximize the Lighthill thrust or the
free swimming speed, over the decision vector z (``study.problem``) with the motor line, the
headings, the command's range and an S_sum bound as constraints (``build_program``), solved
once from a start by SNOPT, or IPOPT where SNOPT is absent (``solve_once``). The order of the
solves is ``study.solve``'s."""

import math

import numpy as np
from pydrake.solvers import IpoptSolver, MathematicalProgram, SnoptSolver, SolverOptions

from fishdrake.study.problem import (CONSTRAINT_TORQUE_FRACTION, LENGTH_UNIT_M, autodiff_function,
                                     scalar_autodiff_function)

#: SNOPT's major-iteration limit: with exact cost gradients the solves end in 10–200 iterations.
DEFAULT_MAJOR_ITERATIONS = 300


def _solver():
    snopt = SnoptSolver()
    if snopt.available() and snopt.enabled():
        return snopt, "SNOPT"
    ipopt = IpoptSolver()
    if ipopt.available():
        return ipopt, "IPOPT"
    raise RuntimeError("neither SNOPT nor IPOPT is available in this pydrake build")


def _add_constraints(prog, z, problem, rows, s_sum_ref=None):
    """The constraints ``rows`` ((key, lower, upper): problem.evaluate(z)[key] with its
    "<key>_jacobian"; "s_sum" its value over ``s_sum_ref``) as one constraint of stacked
    rows, in this order: one Python callback per SNOPT evaluation instead of one per key
    (the same rows and bounds SNOPT sees, so the same iterates)."""

    def parts(out, key):
        if key == "s_sum":
            s, g = out["s_sum"]
            return np.array([s / s_sum_ref]), g[None, :] / s_sum_ref
        return out[key], out[key + "_jacobian"]

    def function(values):
        out = problem.evaluate(values)
        stacked = [parts(out, key) for key, _, _ in rows]
        return np.concatenate([v for v, _ in stacked]), np.concatenate([j for _, j in stacked])

    prog.AddConstraint(autodiff_function(function), np.concatenate([lo for _, lo, _ in rows]),
                       np.concatenate([hi for _, _, hi in rows]), z)


def build_program(problem, objective, lower, upper, total, s_sum_bound=math.inf, s_ref=1.0, thrust_ref=1.0,
                  line_bound=CONSTRAINT_TORQUE_FRACTION, speed_ref=1.0):
    """(MathematicalProgram, z): minimize S_sum / s_ref ("S_sum"), or maximize the mean thrust
    ("thrust": Lighthill's) / thrust_ref or the swim speed ("speed": the free swimmer's at its
    own speed, ``DesignProblem.speed``) / speed_ref
    over z in [lower, upper] with Σ L = total, the motor line within ±``line_bound`` at every
    sample, every heading within its limit and S_sum ≤ ``s_sum_bound``."""
    n, m, k = problem.n, problem.size, problem.samples
    prog = MathematicalProgram()
    z = prog.NewContinuousVariables(m, "z")
    prog.AddBoundingBoxConstraint(lower, upper, z)
    prog.AddLinearEqualityConstraint(np.concatenate([np.ones(n), np.zeros(m - n)])[None, :],
                                     [total / LENGTH_UNIT_M], z)
    key, sign, scale = ("s_sum", 1.0, s_ref) if objective == "S_sum" else (
        ("thrust", -1.0, thrust_ref) if objective == "thrust" else ("speed", -1.0, speed_ref))

    def cost(values):
        value, gradient = problem.speed(values) if key == "speed" else problem.evaluate(values)[key]
        return np.array([sign * value / scale]), sign * gradient[None, :] / scale

    prog.AddCost(scalar_autodiff_function(cost), vars=z)
    rows = [("line", np.full(2 * n * k, -line_bound), np.full(2 * n * k, line_bound)),
            ("heading", np.full(n * k, -1.0), np.full(n * k, 1.0))]
    if problem.gains is not None:  # the command the servos receive stays within the joint range
        rows.append(("command", np.full(n, -np.inf), np.ones(n)))
    if np.isfinite(s_sum_bound):
        rows.append(("s_sum", np.array([-np.inf]), np.array([s_sum_bound / s_ref])))
    _add_constraints(prog, z, problem, rows, s_ref)
    return prog, z


def solve_once(problem, objective, z0, lower, upper, total, s_sum_bound=math.inf, s_ref=1.0, thrust_ref=1.0,
               max_iterations=DEFAULT_MAJOR_ITERATIONS, line_bound=CONSTRAINT_TORQUE_FRACTION, speed_ref=1.0):
    """One SNOPT (or IPOPT) solve of ``build_program``'s program from z0. Returns
    (z, status, success, solver name)."""
    prog, z = build_program(problem, objective, lower, upper, total, s_sum_bound, s_ref, thrust_ref, line_bound,
                            speed_ref)
    solver, name = _solver()
    options = SolverOptions()
    if name == "SNOPT":
        options.SetOption(solver.solver_id(), "Major iterations limit", int(max_iterations))
        options.SetOption(solver.solver_id(), "Major optimality tolerance", 1e-4)
        options.SetOption(solver.solver_id(), "Major feasibility tolerance", 1e-6)
    else:
        options.SetOption(solver.solver_id(), "max_iter", int(max_iterations))
    solution = solver.Solve(prog, np.clip(z0, lower, upper), options)
    status = str(solution.get_solution_result()).split(".")[-1]
    if name == "SNOPT" and not solution.is_success():
        status += f" (SNOPT info {solution.get_solver_details().info})"
    return np.asarray(solution.GetSolution(z)), status, bool(solution.is_success()), name
