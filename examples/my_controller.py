"""An external control law for prs3: PD with feed-forward, no dynamic model needed.

    τ = m·q̈_d + b·q̇_d + w − K_p·e − K_d·ė        (e = q − q_d, per slider)

m, b and w are a per-slider effective mass, viscous coefficient and weight: a model-free
stand-in for M(q)·q̈_d + friction + G(q). Nothing in prs3 changes to use it:

* from a file:           prs3 controllers --controller-file examples/my_controller.py
                         (and ``--controller-file PATH --controller pd-ff`` wherever a
                         controller is chosen)
* from your own package: declare the entry point in its pyproject.toml

      [project.entry-points."prs3.controllers"]
      pd-ff = "my_package.my_controller:PDFeedForward"

* from Python:           server.control.create_controller("pd-ff", None, params,
                         {"kp": 2e4}, files=["examples/my_controller.py"])

The gains are declared like the built-in ones (name, unit, default, bounds, positivity), so
they are validated, listed by the CLI and tuned live from the console the same way, and
the base class gives the output limit, saturation report, gain ramps and bumpless
switching.
"""

from __future__ import annotations

from server.control import Controller, GainSpec, JointReference, JointState


class PDFeedForward(Controller):
    """PD with mass, damping and weight feed-forward (model-free tracking law)."""

    name = "pd-ff"
    title = "PD + feed-forward"
    family = "example, tracking"
    equation = "tau = m q''_d + b q'_d + w - Kp e - Kd e'"
    needs_model = False
    tracking = True
    gain_specs = (
        GainSpec("kp", "N/m", 1.5e4, upper=1e8, symbol="K_p", description="position gain"),
        GainSpec("kd", "N*s/m", 1.0e3, upper=1e6, symbol="K_d", description="velocity gain on e'"),
        GainSpec("mass", "kg", 15.0, upper=1e3, positive=False, description="effective mass per slider"),
        GainSpec("damping", "N*s/m", 40.0, upper=1e5, positive=False, description="viscous feed-forward"),
        GainSpec("weight", "N", 0.0, lower=-1e4, upper=1e4, positive=False,
                 description="constant force feed-forward (the load each slider carries)"),
    )

    def compute(self, t: float, dt: float, state: JointState, reference: JointReference):
        k = self.k  # the gains in effect this period (ramped), one 3-vector per name
        e = state.position - reference.position
        edot = state.velocity - reference.velocity
        return (k["mass"] * reference.acceleration + k["damping"] * reference.velocity + k["weight"]
                - k["kp"] * e - k["kd"] * edot)
