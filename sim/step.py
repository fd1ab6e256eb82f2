"""One time step of the finest level, and the kernel that takes steps: ``advance``.

Levels step at their own rate (sim.schedule): at each step of the finest level's h the levels
whose step begins kick, v += h_l M^-1 f_l with h_l = 2^(f - l) h, and every free vertex drifts.
``step_stages`` reads as the table of contents of a step: the kicking levels' element forces,
forces of hanging vertices to their masters, contact offsets of an embedded surface, the kick
fused with the drift and contact (today's symplectic Euler when one level is active),
prescribed vertices, hanging vertices onto their masters (so every kick reads them resolved).
``advance`` takes ``count`` steps: on one thread in one launch (``serial``, the CPU with a
small active set: a launch and the thread pool's hand-offs cost more than a step of a few
hundred elements), with the switching passes due among them; or one step with parallel
loops. A static solve's step (``relax``, every level at the finest step) also sums its
residual and applies kinetic damping.
"""
import taichi as ti

from sim.active_set import gather_to_masters, resolve_hanging
from sim.contact import apply_contact, update_offsets
from sim.forces import force_pass
from sim.prescribed import apply_prescribed
from sim.schedule import coarsest_kicking_func, full_pass_func, pass_due_func
from sim.slots import Count, Parameter, Sum
from sim.switching import marks

nd = ti.types.ndarray()
tpl = ti.template()


@ti.func
def kicking_slots(multirate, substep, counts: tpl, level_active_count: tpl):
    """(first active slot that kicks at ``substep`` of the cycle, kick_finest for sim.forces):
    multi-rate, the levels from sim.schedule.coarsest_kicking on, scaled to their own steps;
    else every slot, unscaled."""
    first_slot, kick_finest = 0, -1
    if multirate:
        finest = counts[Count.FINEST_LEVEL]
        for L in range(coarsest_kicking_func(substep, counts[Count.COARSEST_LEVEL], finest)):
            first_slot = first_slot + level_active_count[L]
        kick_finest = finest
    return first_slot, kick_finest


@ti.func
def integrate(dt, step, x: tpl, v: tpl, f: tpl, external_force: tpl, vertex_mass: tpl, free_list: tpl, counts: tpl,
              parameters: tpl, collider_kind: tpl, collider_size: tpl, collider_mu: tpl, collider_path: tpl,
              impulse: tpl, contact_offset: tpl, free_axes: tpl):
    """The kick of f (the kicking levels' impulses over dt, sim.forces) fused with the drift of
    every free vertex: gravity, external forces and mass-proportional damping, x += dt v, then
    contact (sim.contact). With every level kicking unscaled, symplectic Euler."""
    gravity = ti.Vector([parameters[Parameter.GRAVITY_X], parameters[Parameter.GRAVITY_Y],
                         parameters[Parameter.GRAVITY_Z]])
    damping = parameters[Parameter.DAMPING]
    for k in range(counts[Count.FREE]):
        i = free_list[k]
        mass = vertex_mass[i]
        force = f[i] + external_force[i]
        vi = v[i] + dt * (force / mass + gravity)
        vi /= 1.0 + dt * damping
        xi = x[i] + dt * vi
        xi, vi = apply_contact(i, mass, xi, vi, x[i], dt, step, counts, collider_kind, collider_size, collider_mu,
                               collider_path, impulse, contact_offset, free_axes)
        v[i] = vi
        x[i] = xi


@ti.func
def step_stages(element: tpl, dt, step, first_slot, kick_finest, x: tpl, v: tpl, tet_active: tpl, tet_strain: tpl,
                tet_nodes: tpl, tet_level: tpl, tet_Dm_inv: tpl, tet_rest_volume: tpl, tet_constants: tpl,
                constants_C: tpl, constants_D: tpl, constants_stiffness: tpl, vertex_rest: tpl, vertex_master: tpl,
                vertex_master_weight: tpl, level_vertex_start: tpl, active_list: tpl, counts: tpl, needed_list: tpl,
                free_list: tpl, hanging_list: tpl, hanging_count: tpl, vertex_node_start: tpl, vertex_nodes: tpl,
                vertex_mass: tpl, node_force: tpl, f: tpl, external_force: tpl, parameters: tpl, tet_face_load: tpl,
                pressure_value: tpl, collider_kind: tpl, collider_size: tpl, collider_mu: tpl, collider_path: tpl,
                impulse: tpl, free_axes: tpl, contact_offset: tpl, sample_tet: tpl, sample_bary: tpl,
                sample_overhang: tpl, sample_level: tpl, prescribed_vertex: tpl, prescribed_path: tpl):
    """One finest step of dt (s), the slots from first_slot on kicking (kicking_slots); ``step``:
    its index in the launch's collider and prescribed paths. Hanging vertices are put back on
    their masters last, so positions read between steps are crack-free."""
    force_pass(element, first_slot, kick_finest, x, v, tet_nodes, tet_level, tet_Dm_inv, tet_rest_volume,
               tet_constants, constants_C, constants_D, constants_stiffness, tet_strain, node_force, tet_face_load,
               pressure_value, active_list, counts, needed_list, vertex_node_start, vertex_nodes, f)
    gather_to_masters(f, hanging_list, hanging_count, level_vertex_start, vertex_master, vertex_master_weight)
    update_offsets(element, step, x, tet_active, tet_nodes, tet_Dm_inv, counts, sample_tet, sample_bary,
                   sample_overhang, sample_level, contact_offset, collider_kind, collider_size, collider_path)
    integrate(dt, step, x, v, f, external_force, vertex_mass, free_list, counts, parameters, collider_kind,
              collider_size, collider_mu, collider_path, impulse, contact_offset, free_axes)
    apply_prescribed(step, counts[Count.PRESCRIBED], prescribed_vertex, prescribed_path, vertex_rest, x, v)
    resolve_hanging(x, v, hanging_list, hanging_count, level_vertex_start, vertex_master, vertex_master_weight)


@ti.func
def _relax_before(relax, v: tpl, free_list: tpl, counts: tpl, velocity_before: tpl):
    # The relax loops serial: a parallel loop costs a hand-off to the thread pool even when it
    # is empty, as it is but in static solves, and a vertex's work here is a few flops.
    ti.loop_config(serialize=True)
    for k in range(counts[Count.FREE] if relax else 0):
        i = free_list[k]
        velocity_before[i] = v[i]


@ti.func
def _relax_after(relax, dt, x: tpl, v: tpl, f: tpl, vertex_mass: tpl, free_list: tpl, counts: tpl, parameters: tpl,
                 reductions: tpl, velocity_before: tpl, hanging_list: tpl, hanging_count: tpl,
                 level_vertex_start: tpl, vertex_master: tpl, vertex_master_weight: tpl):
    """A static solve's step: its residual force and kinetic energy summed in reductions, then
    kinetic damping (past a peak of kinetic energy, all velocities zero)."""
    free = counts[Count.FREE] if relax else 0
    gravity = ti.Vector([parameters[Parameter.GRAVITY_X], parameters[Parameter.GRAVITY_Y],
                         parameters[Parameter.GRAVITY_Z]])
    if relax:
        reductions[Sum.RESIDUAL] = 0.0
        reductions[Sum.ACTING] = 0.0
        reductions[Sum.KINETIC] = 0.0
    ti.loop_config(serialize=True)
    for k in range(free):
        i = free_list[k]
        mass = vertex_mass[i]
        residual = mass * (v[i] - velocity_before[i]) / dt
        weight = mass * gravity
        reductions[Sum.RESIDUAL] += residual.dot(residual)
        reductions[Sum.ACTING] += f[i].dot(f[i]) + weight.dot(weight)
        reductions[Sum.KINETIC] += 0.5 * mass * v[i].dot(v[i])
    past_peak = 0
    if relax:
        past_peak = reductions[Sum.KINETIC] < reductions[Sum.PREVIOUS_KINETIC]
        reductions[Sum.PREVIOUS_KINETIC] = 0.0 if past_peak else reductions[Sum.KINETIC]
    ti.loop_config(serialize=True)
    for k in range(free if past_peak else 0):
        v[free_list[k]] = ti.Vector([0.0, 0.0, 0.0])
    if relax:
        resolve_hanging(x, v, hanging_list, hanging_count, level_vertex_start, vertex_master, vertex_master_weight)


@ti.func
def _step(element: tpl, dt, row, first_slot, kick_finest, relax, x: tpl, v: tpl, tet_active: tpl, tet_strain: tpl,
          tet_nodes: tpl, tet_level: tpl, tet_Dm_inv: tpl, tet_rest_volume: tpl, tet_constants: tpl, constants_C: tpl,
          constants_D: tpl, constants_stiffness: tpl, vertex_rest: tpl, vertex_master: tpl, vertex_master_weight: tpl,
          level_vertex_start: tpl, active_list: tpl, counts: tpl, needed_list: tpl, free_list: tpl, hanging_list: tpl,
          hanging_count: tpl, vertex_node_start: tpl, vertex_nodes: tpl, vertex_mass: tpl, node_force: tpl, f: tpl,
          external_force: tpl, parameters: tpl, reductions: tpl, tet_face_load: tpl, pressure_value: tpl,
          collider_kind: tpl, collider_size: tpl, collider_mu: tpl, collider_path: tpl, impulse: tpl, free_axes: tpl,
          contact_offset: tpl, sample_tet: tpl, sample_bary: tpl, sample_overhang: tpl, sample_level: tpl,
          prescribed_vertex: tpl, prescribed_path: tpl, velocity_before: tpl):
    """step_stages, with a static solve's bookkeeping around it when ``relax``."""
    _relax_before(relax, v, free_list, counts, velocity_before)
    step_stages(element, dt, row, first_slot, kick_finest, x, v, tet_active, tet_strain, tet_nodes, tet_level,
                tet_Dm_inv, tet_rest_volume, tet_constants, constants_C, constants_D, constants_stiffness, vertex_rest,
                vertex_master, vertex_master_weight, level_vertex_start, active_list, counts, needed_list, free_list,
                hanging_list, hanging_count, vertex_node_start, vertex_nodes, vertex_mass, node_force, f,
                external_force, parameters, tet_face_load, pressure_value, collider_kind, collider_size, collider_mu,
                collider_path, impulse, free_axes, contact_offset, sample_tet, sample_bary, sample_overhang,
                sample_level, prescribed_vertex, prescribed_path)
    _relax_after(relax, dt, x, v, f, vertex_mass, free_list, counts, parameters, reductions, velocity_before,
                 hanging_list, hanging_count, level_vertex_start, vertex_master, vertex_master_weight)


@ti.kernel
def advance(serial: ti.template(), element: ti.template(), dt: float, count: ti.i32, path_row: ti.i32,
            substep: ti.i32, multirate: ti.i32, relax: ti.i32, pass_wait: ti.i32, interval: ti.i32,
            pass_index: ti.i32, full_every: ti.i32, x: nd, v: nd, tet_active: nd, tet_strain: nd, tet_nodes: nd,
            tet_level: nd, tet_parent: nd, tet_first_child: nd, tet_Dm_inv: nd, tet_rest_volume: nd,
            tet_constants: nd, constants_C: nd, constants_D: nd, constants_stiffness: nd, constants_range: nd,
            vertex_rest: nd, vertex_master: nd, vertex_master_weight: nd, level_vertex_start: nd, active_list: nd,
            level_active_count: nd, counts: nd, needed_list: nd, free_list: nd, hanging_list: nd,
            hanging_count: nd, vertex_node_start: nd, vertex_nodes: nd, vertex_mass: nd, node_force: nd, f: nd,
            external_force: nd, parameters: nd, reductions: nd, tet_face_load: nd, pressure_value: nd,
            collider_kind: nd, collider_size: nd, collider_mu: nd, collider_path: nd, impulse: nd, free_axes: nd,
            contact_offset: nd, sample_tet: nd, sample_bary: nd, sample_overhang: nd, sample_level: nd,
            prescribed_vertex: nd, prescribed_path: nd, own_node_strain: nd, node_strain: nd, tet_switch: nd,
            velocity_before: nd) -> ti.types.vector(5, ti.i32):
    """``count`` finest steps of dt (s) from step ``substep`` of a cycle (sim.schedule; multirate
    0: every level at every step), step s at row path_row + s of the colliders' and prescribed
    paths (sim.contact.PATH_CAPACITY rows a launch). serial: on one thread, with the switching
    passes sim.schedule.pass_due puts among them (pass_wait: finest steps before passes may
    run, NEVER for none; interval: the steps after one before the next; pass_index, full_every:
    the next pass's index in the run, and sim.schedule.full_pass's period); it stops before the
    step of the first pass that marks a switch, for the host to apply. Otherwise count is 1,
    with parallel loops and no pass. relax: a static solve's step (count 1, multirate 0).
    Returns (steps taken, refined, coarsened by the pass that stopped it, passes run, pass_wait
    after the steps taken)."""
    taken, refined, coarsened, ran, wait = count, 0, 0, 0, pass_wait
    cycle = 1
    if multirate:
        cycle = 1 << (counts[Count.FINEST_LEVEL] - counts[Count.COARSEST_LEVEL])
    if ti.static(serial):
        ti.loop_config(serialize=True)
        for s in range(count):
            at = (substep + s) % cycle
            if pass_due_func(at, wait):
                full = full_pass_func(pass_index + ran, full_every)
                marks(element, full, x, tet_nodes, tet_Dm_inv, tet_rest_volume, tet_level, tet_parent,
                      tet_first_child, tet_constants, constants_C, constants_stiffness, constants_range,
                      vertex_master, vertex_master_weight, tet_active, tet_strain, active_list, counts, needed_list,
                      vertex_node_start, vertex_nodes, own_node_strain, node_strain, tet_switch, parameters,
                      reductions)
                ran += 1
                wait = interval
                refined, coarsened = counts[Count.REFINED], counts[Count.COARSENED]
                if refined + coarsened > 0:
                    taken = s
                    break
            first_slot, kick_finest = kicking_slots(multirate, at, counts, level_active_count)
            _step(element, dt, path_row + s, first_slot, kick_finest, relax, x, v, tet_active, tet_strain, tet_nodes,
                  tet_level, tet_Dm_inv, tet_rest_volume, tet_constants, constants_C, constants_D,
                  constants_stiffness, vertex_rest, vertex_master, vertex_master_weight, level_vertex_start,
                  active_list, counts, needed_list, free_list, hanging_list, hanging_count, vertex_node_start,
                  vertex_nodes, vertex_mass, node_force, f, external_force, parameters, reductions, tet_face_load,
                  pressure_value, collider_kind, collider_size, collider_mu, collider_path, impulse, free_axes,
                  contact_offset, sample_tet, sample_bary, sample_overhang, sample_level, prescribed_vertex,
                  prescribed_path, velocity_before)
            wait -= 1
    else:
        first_slot, kick_finest = kicking_slots(multirate, substep % cycle, counts, level_active_count)
        _step(element, dt, path_row, first_slot, kick_finest, relax, x, v, tet_active, tet_strain, tet_nodes,
              tet_level, tet_Dm_inv, tet_rest_volume, tet_constants, constants_C, constants_D, constants_stiffness,
              vertex_rest, vertex_master, vertex_master_weight, level_vertex_start, active_list, counts, needed_list,
              free_list, hanging_list, hanging_count, vertex_node_start, vertex_nodes, vertex_mass, node_force, f,
              external_force, parameters, reductions, tet_face_load, pressure_value, collider_kind, collider_size,
              collider_mu, collider_path, impulse, free_axes, contact_offset, sample_tet, sample_bary,
              sample_overhang, sample_level, prescribed_vertex, prescribed_path, velocity_before)
        wait -= 1
    return ti.Vector([taken, refined, coarsened, ran, wait])
