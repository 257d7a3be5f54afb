"""Registry of benchmark scenarios: name -> function(quick: bool) -> result dict."""
from . import (ch3_bent_release, ch3_cantilever, ch3_circle, ch3_follower, ch3_helix, ch3_rubber_gravity, ch3_sections,
               circle_bending, contact_query, convergence, evaluation_cost, friction, friction_twist, haptic_loop,
               helix_insertion, lumen, nav_env, node_latency, realtime_step, sawtooth, siphon, sphere_push_pull)

SCENARIOS = {
    "circle_bending": circle_bending.run,
    "sphere_push_pull": sphere_push_pull.run,
    "helix_insertion": helix_insertion.run,
    "realtime_step": realtime_step.run,
    "friction_withdrawal": friction.run,
    "friction_twist": friction_twist.run,
    "convergence": convergence.run,
    "contact_query": contact_query.run,
    "evaluation_cost": evaluation_cost.run,
    "node_latency": node_latency.run,
    "haptic_loop": haptic_loop.run,
    "nav_env": nav_env.run,
    "lumen": lumen.run,
    "siphon": siphon.run,
    "sawtooth": sawtooth.run,
    "ch3_circle": ch3_circle.run,
    "ch3_follower": ch3_follower.run,
    "ch3_helix": ch3_helix.run,
    "ch3_sections": ch3_sections.run,
    "ch3_cantilever": ch3_cantilever.run,
    "ch3_bent_release": ch3_bent_release.run,
    "ch3_rubber_gravity": ch3_rubber_gravity.run,
}
