"""Chain -> ``openmm.System``: the OpenMM form of the model, the API users build on.

Contract: :func:`build_system` turns a :class:`~openmm_chain.chain.Chain` into a frozen
:class:`ChainSystem` (the ``openmm.System``, the initial positions and the force-group
layout). Its energy and forces equal
:func:`openmm_chain.potentials.energy_and_forces` (the NumPy twin) at every
configuration; ``tests/test_openmm_system.py`` checks that to 1e-10 on the Reference
platform. Every law comes from :mod:`openmm_chain.potentials` (one source of truth).

Forces (one force group each, see :data:`FORCE_GROUPS`):

* ``springs`` - ``CustomBondForce`` :data:`~openmm_chain.potentials.SPRING_EXPRESSION` on
  ``r = |x_j - x_i|``, per-bond rest length ``l``, global ``chain_gamma``. The r-based
  form is kept (not a ``CustomCompoundBondForce`` on the signed separation
  ``x_j - x_i``, which also works in 1D) because it is the one that carries over to 2D
  and 3D; in the ordered region both are the same function,
  and the order guard below gives the signed form's protection against swaps.
* ``repulsion`` - ``CustomNonbondedForce`` :data:`~openmm_chain.potentials.REPULSION_EXPRESSION`,
  ``CutoffNonPeriodic`` at ``chain.cutoff``, globals ``chain_eps`` and ``chain_rc``.
  Pairs given as ``contact_pairs`` are excluded from it and carried by ``contacts``.
* ``guard`` - ``CustomCompoundBondForce`` :data:`~openmm_chain.potentials.GUARD_EXPRESSION`
  on the signed gap of each order-adjacent pair ``(i, i + 1)``; zero above
  ``chain_guard_gap``, so it does no work at an equilibrium whose gaps exceed it.
* ``contacts`` - ``CustomBondForce`` with the repulsion law on an explicit list of pairs.
  Why: the CPU platform evaluates ``CustomNonbondedForce`` in single precision on
  positions (|x| up to 5N nm: r is uncertain by ~1e-3 nm at contact, the force by
  ~5e-2 kJ/mol/nm), while ``CustomBondForce`` is double precision there. Listing the
  pairs near contact as bonds (and, with ``nonbonded=False``, leaving the nonbonded
  force out) makes the forces exact to round-off on CPU;
  :func:`openmm_chain.relax.relax_openmm` uses that for its convergence stage, over
  windows of the ordered chain (:func:`contact_band`).

Motion is 1D: every particle starts at ``y = z = 0``, every force is central or along x,
so y and z forces are exactly 0; the integrators of :mod:`openmm_chain.relax` also mask
y and z.

Units: nm, ps, kJ/mol, amu (OpenMM's; the paper's lengths and stiffness map one-to-one).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property
from types import MappingProxyType

import numpy as np

from ._validate import check_array, check_float, strip_units
from .potentials import (
    DEFAULT_GUARD_K,
    GUARD_EXPRESSION,
    REPULSION_EXPRESSION,
    SPRING_EXPRESSION,
    resolve_guard_gap,
)

__all__ = ["ChainSystem", "build_system", "with_contacts", "openmm_topology",
           "spring_force", "harmonic_spring_force", "repulsion_force", "guard_force",
           "contact_band",
           "unit_mass_system",
           "FORCE_GROUPS", "GLOBAL_PARAMETERS"]

#: Force group of each force of the System (fixed layout, so integrators and
#: ``getState(groups=...)`` can select them by name).
FORCE_GROUPS = MappingProxyType({"springs": 0, "repulsion": 1, "guard": 2, "contacts": 3})

#: Global parameters a Context exposes (``context.setParameter(name, value)``).
GLOBAL_PARAMETERS = ("chain_gamma", "chain_eps", "chain_rc", "chain_guard_k",
                     "chain_guard_gap")


@dataclass(frozen=True, eq=False)
class ChainSystem:
    """An OpenMM System of a chain, with what is needed to run it.

    Attributes
    ----------
    system : openmm.System
        One particle per mass; forces in the groups of :data:`FORCE_GROUPS`.
    xyz : ndarray, shape (n, 3), nm
        Initial positions ``(x0, 0, 0)`` as a plain array (:attr:`positions` is the
        same as an OpenMM Quantity).
    groups : mapping str -> int
        Force group of each force (:data:`FORCE_GROUPS`).
    guard_gap : float or None, nm
        Gap below which the order guard acts (None: no guard).
    guard_k : float, kJ/mol/nm^2
        Guard stiffness.
    contact_pairs : ndarray of int64, shape (p, 2)
        Pairs carried by the double-precision ``contacts`` force (excluded from the
        ``CustomNonbondedForce``).
    masses : ndarray, shape (n,), amu
    """

    system: object
    xyz: np.ndarray
    groups: MappingProxyType
    guard_gap: float | None
    guard_k: float
    contact_pairs: np.ndarray
    masses: np.ndarray
    nonbonded: bool = True
    parameters: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        """Number of particles (masses)."""
        return int(self.xyz.shape[0])

    # -- the objects openmm.app and mdtraj users expect -----------------------------------

    @property
    def positions(self):
        """Initial positions, an ``openmm.unit.Quantity`` of shape (n, 3) in nm (as
        ``PDBFile.positions``): pass it to ``Simulation.context.setPositions``."""
        import openmm.unit as u

        return u.Quantity(self.xyz, u.nanometer)

    @cached_property
    def topology(self):
        """An ``openmm.app.Topology``: one atom per particle (residue ``MAS``, no
        element), one bond per linked pair of the ``springs`` force
        (:func:`openmm_topology`). Made once, on first use."""
        springs = next(self.system.getForce(k) for k in range(self.system.getNumForces())
                       if self.system.getForce(k).getName() == "springs")
        edges = [springs.getBondParameters(b)[:2] for b in range(springs.getNumBonds())]
        return openmm_topology(self.n, edges)

    @cached_property
    def mdtraj_topology(self):
        """The same topology as an ``mdtraj.Topology`` (atoms are mdtraj virtual sites),
        e.g. for ``mdtraj.Trajectory(xyz, topology)``."""
        import mdtraj as md

        return md.Topology.from_openmm(self.topology)

    def serialize(self) -> str:
        """The System as OpenMM XML (``openmm.XmlSerializer.serialize``); read it back
        with ``openmm.XmlSerializer.deserialize``."""
        import openmm

        return openmm.XmlSerializer.serialize(self.system)

    @property
    def present(self) -> tuple:
        """Names of the force groups this System has forces in."""
        names = ["springs"]
        if self.nonbonded:
            names.append("repulsion")
        if self.guard_gap is not None:
            names.append("guard")
        if self.contact_pairs.size:
            names.append("contacts")
        return tuple(names)

    def group_mask(self, *names) -> int:
        """Bit mask of the named force groups (default: all present), for
        ``getState(groups=...)``."""
        return sum(1 << self.groups[name] for name in (names or self.present))

    def group_set(self, *names) -> set:
        """Set of the named force groups (default: all present), for
        ``Integrator.setIntegrationForceGroups``."""
        return {self.groups[name] for name in (names or self.present)}


def openmm_topology(n: int, edges):
    """An ``openmm.app.Topology`` of ``n`` masses and the links ``edges``: one chain,
    one residue ``MAS``, atoms ``M0``... ``M{n-1}`` without element, each linked pair
    bonded once (springs in parallel give one bond).

    Examples
    --------
    >>> top = openmm_topology(3, [(0, 1), (1, 2), (0, 1)])
    >>> top.getNumAtoms(), top.getNumBonds()
    (3, 2)
    """
    import openmm.app as app

    top = app.Topology()
    residue = top.addResidue("MAS", top.addChain())
    atoms = [top.addAtom(f"M{i}", None, residue) for i in range(int(n))]
    for i, j in sorted({(min(i, j), max(i, j)) for i, j in np.asarray(edges, int).tolist()}):
        top.addBond(atoms[i], atoms[j])
    return top


def _repulsion_bond_expression() -> str:
    # The same law as the CustomNonbondedForce, written once in potentials.py.
    return REPULSION_EXPRESSION


def _contact_force(eps: float, rc: float):
    """An empty ``contacts`` force (the repulsion law as a double-precision
    CustomBondForce)."""
    import openmm

    contacts = openmm.CustomBondForce(_repulsion_bond_expression())
    contacts.setName("contacts")
    # Same names as the nonbonded force's globals: one Context parameter drives both.
    contacts.addGlobalParameter("chain_eps", eps)
    contacts.addGlobalParameter("chain_rc", rc)
    contacts.setForceGroup(FORCE_GROUPS["contacts"])
    return contacts


def _swig_self(obj):
    """The SWIG object behind an OpenMM proxy (its ``this``), else the proxy itself.

    Why: a SWIG function given the proxy looks its ``this`` attribute up on every call,
    ~0.4 us, which was ~2/3 of an ``addBond`` call (6,000 ``HarmonicBondForce`` bonds:
    1.0 ms given ``this``, 3.6 ms given the proxy); given ``this`` it takes the pointer
    directly. The same C++ call either way."""
    return getattr(obj, "this", obj)


def _add_bonds(force, *columns) -> None:
    """``force.addBond(*row)`` for each row of ``columns`` (lists of Python ints and
    floats, or of parameter tuples), as one ``map`` over the SWIG function the ``addBond``
    method wraps, given the force's SWIG object (:func:`_swig_self`): ~0.15 us a bond
    instead of ~1 us for the method, which is the cost of building a System of 1e4-1e6
    bonds. Falls back to the method where OpenMM's internals differ."""
    import itertools

    try:
        from openmm import _openmm

        raw = getattr(_openmm, f"{type(force).__name__}_addBond")
    except (ImportError, AttributeError):
        for row in zip(*columns, strict=True):
            force.addBond(*row)
        return
    for _ in map(raw, itertools.repeat(_swig_self(force)), *columns):
        pass


#: Sizes whose particles-only System is kept as a template for :func:`unit_mass_system`.
_TEMPLATES_KEPT = 8
_templates = {}


def unit_mass_system(n: int):
    """An ``openmm.System`` of ``n`` particles of mass 1 amu and no forces (for Contexts
    that only evaluate energies and forces, where masses play no part).

    It is a copy (``System``'s C++ copy constructor, ~2 us) of a template kept per ``n``:
    adding the particles from Python takes ~0.35 us each (0.7 ms at N = 2000, on every
    relaxation). The template never gets a force or a virtual site, so a copy shares no
    pointer with it.
    """
    import openmm

    n = int(n)
    template = _templates.get(n)
    if template is None:
        template = _new_unit_mass_system(n)
        while len(_templates) >= _TEMPLATES_KEPT:
            del _templates[next(iter(_templates))]
        _templates[n] = template
    return openmm.System(template)


def _new_unit_mass_system(n: int):
    import itertools

    import openmm

    system = openmm.System()
    try:
        from openmm import _openmm

        add = _openmm.System_addParticle  # no unit check per particle (see _add_bonds)
    except (ImportError, AttributeError):
        for _ in range(n):
            system.addParticle(1.0)
        return system
    for _ in map(add, itertools.repeat(_swig_self(system), n), itertools.repeat(1.0)):
        pass
    return system


def _add_pairs(contacts, pairs) -> None:
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    # two flat tolist()s: Python ints, no numpy scalars and no small list per pair
    _add_bonds(contacts, pairs[:, 0].tolist(), pairs[:, 1].tolist())


def with_contacts(cs: ChainSystem, pairs) -> ChainSystem:
    """Add ``pairs`` to the double-precision ``contacts`` force of ``cs.system`` (created
    if ``cs`` has none) and return the :class:`ChainSystem` that describes the result.

    The System is changed *in place*: adding bonds one by one from Python is the cost
    (~1 us a bond), and copying or rebuilding the System would add that for every bond
    and particle again. Contexts made before keep the forces they were made with (OpenMM
    copies a System's data into a Context at its creation): extend, then make a new
    Context (the 1D OpenMM engine's Newton stage uses :func:`contact_band` windows
    instead, which need no new bonds as contacts form). ``cs`` itself is stale afterwards
    (its ``contact_pairs`` miss the new pairs): use the returned object.

    Parameters
    ----------
    cs : ChainSystem
    pairs : array_like of int, shape (p, 2)
        Pairs ``(i, j)``, ``i < j``, not yet in ``cs.contact_pairs`` (not checked:
        a pair given twice would be counted twice).

    Returns
    -------
    ChainSystem
    """
    pairs = check_array("pairs", pairs, shape=(None, 2), dtype=np.int64)
    if pairs.size and (pairs.min() < 0 or pairs.max() >= cs.n
                       or np.any(pairs[:, 0] >= pairs[:, 1])):
        raise ValueError(f"pairs: expected pairs (i, j), i < j, of indices in "
                         f"[0, {cs.n - 1}]")
    forces = {cs.system.getForce(k).getName(): cs.system.getForce(k)
              for k in range(cs.system.getNumForces())}
    if "contacts" not in forces:
        params = cs.parameters
        forces["contacts"] = _contact_force(params["chain_eps"], params["chain_rc"])
        cs.system.addForce(forces["contacts"])
    _add_pairs(forces["contacts"], pairs)
    if "repulsion" in forces:
        for i, j in pairs.tolist():
            forces["repulsion"].addExclusion(i, j)
    all_pairs = np.concatenate([cs.contact_pairs, pairs])
    all_pairs.setflags(write=False)
    return replace(cs, contact_pairs=all_pairs)


def spring_force(chain):
    """The springs of ``chain`` as an r-based ``CustomBondForce`` (any dimension): one bond
    per link with its rest length ``l``, global ``chain_gamma``, force group "springs"."""
    import openmm

    springs = openmm.CustomBondForce(SPRING_EXPRESSION)
    springs.setName("springs")
    springs.addGlobalParameter("chain_gamma", chain.gamma)
    springs.addPerBondParameter("l")
    # tolist(): Python ints/floats, ~2x faster than numpy scalars
    _add_bonds(springs, chain.edges[:, 0].tolist(), chain.edges[:, 1].tolist(),
               [(rest,) for rest in chain.rest_length.tolist()])
    springs.setForceGroup(FORCE_GROUPS["springs"])
    return springs


def harmonic_spring_force(chain):
    """The springs of ``chain`` as OpenMM's native ``HarmonicBondForce``: one bond per link
    with length ``l`` and stiffness ``k = gamma / l`` (force group "springs").

    The same law as :func:`spring_force` (:data:`~openmm_chain.potentials.SPRING_EXPRESSION`,
    ``0.5 gamma / l (r - l)^2``) and, on the Reference platform, the same energies and
    forces bit for bit: ``0.5 k = (0.5 gamma) / l`` and ``k (r - l) = (0.5 gamma / l)
    (2 (r - l))`` exactly, a factor 2 being exact in floating point
    (``tests/test_openmm_system.py`` checks it). Why: the 1D OpenMM engine builds it on
    every relaxation, and for the 6,000 links of WS k = 6 at N = 2000 (CPU time, one
    process) the force takes 1.0 ms to build against 2.6 ms (both with
    :func:`_add_bonds`), its Context 0.6 ms against 1.0-1.2 ms, and a read 0.07-0.12 ms
    against 0.11-0.19 ms. It has no ``chain_gamma``
    global parameter: gamma is in each bond's stiffness, so this force is for Contexts
    that evaluate one chain (the 1D OpenMM engine's), not for the user's System.
    """
    import openmm

    springs = openmm.HarmonicBondForce()
    springs.setName("springs")
    rest = chain.rest_length
    # tolist(): Python ints/floats, ~2x faster than numpy scalars
    _add_bonds(springs, chain.edges[:, 0].tolist(), chain.edges[:, 1].tolist(),
               rest.tolist(), (chain.gamma / rest).tolist())
    springs.setForceGroup(FORCE_GROUPS["springs"])
    return springs


def repulsion_force(chain):
    """The repulsion on every pair of ``chain`` closer than its cutoff, as a
    ``CustomNonbondedForce`` (CutoffNonPeriodic, no switching, no long-range correction,
    no exclusions; globals ``chain_eps``, ``chain_rc``; force group "repulsion")."""
    import openmm

    repulsion = openmm.CustomNonbondedForce(REPULSION_EXPRESSION)
    repulsion.setName("repulsion")
    repulsion.addGlobalParameter("chain_eps", chain.eps)
    repulsion.addGlobalParameter("chain_rc", chain.cutoff)
    repulsion.setNonbondedMethod(openmm.CustomNonbondedForce.CutoffNonPeriodic)
    repulsion.setCutoffDistance(chain.cutoff)
    repulsion.setUseSwitchingFunction(False)
    repulsion.setUseLongRangeCorrection(False)
    add = repulsion.addParticle
    for _ in range(chain.n):
        add([])
    repulsion.setForceGroup(FORCE_GROUPS["repulsion"])
    return repulsion


def guard_force(n: int, guard_gap: float, guard_k: float):
    """The order guard of ``n`` masses as a ``CustomCompoundBondForce`` on the signed gap
    of each order-adjacent pair ``(i, i + 1)`` (globals ``chain_guard_k``,
    ``chain_guard_gap``; force group "guard")."""
    import openmm

    guard = openmm.CustomCompoundBondForce(2, GUARD_EXPRESSION)
    guard.setName("guard")
    guard.addGlobalParameter("chain_guard_k", guard_k)
    guard.addGlobalParameter("chain_guard_gap", guard_gap)
    add = guard.addBond
    for i in range(int(n) - 1):
        add((i, i + 1), ())
    guard.setForceGroup(FORCE_GROUPS["guard"])
    return guard


#: OpenMM's number of force groups: :func:`contact_band` puts offsets 1 .. 31 in groups
#: 0 .. 30 and every larger offset in group 31.
MAX_FORCE_GROUPS = 32


def contact_band(stride: int, band: int, eps: float, rc: float):
    """A System of ``stride + band`` particles whose ``contacts`` forces (the repulsion law
    as double-precision ``CustomBondForce`` s) hold every pair ``(p, p + o)`` with
    ``p < stride`` and ``1 <= o <= band``, one force per offset ``o``, in force group
    ``min(o, 32) - 1``.

    It is a *window* of an ordered 1D chain: with the particles at the positions of masses
    ``s .. s + stride + band - 1``, it gives the repulsion of every pair whose left mass is
    one of ``s .. s + stride - 1`` and whose offset in order is at most ``band``. Windows at
    ``s = 0, stride, 2 stride, ...`` count each such pair exactly once, so when no pair
    within the cutoff is more than ``band`` places apart they give the whole repulsion
    (pairs beyond the cutoff contribute exactly 0: the law's ``step``). The bonds do not
    depend on the chain, so one System of ``stride * band`` bonds serves every window of
    every state, however the contacts change; only a wider band needs a new one.

    Why one force group per offset: ``getState(groups=(1 << b) - 1)`` then evaluates the
    offsets up to ``b`` only (up to 31; from 32 on, all), so a window whose pairs within
    the cutoff are at most ``b < band`` apart costs ``stride * b`` bonds, not
    ``stride * band``. The forces are those of one force holding every bond in the same
    order, bit for bit (each force adds into the same array, offset after offset); the
    energy is summed per offset first.

    Parameters
    ----------
    stride, band : int
        Left masses per window and largest offset, both >= 1.
    eps : float, kJ/mol nm
    rc : float, nm
        Repulsion strength and cutoff (globals ``chain_eps``, ``chain_rc``).

    Returns
    -------
    openmm.System
    """

    stride, band = int(stride), int(band)
    if stride < 1 or band < 1:
        raise ValueError(f"stride, band: expected integers >= 1, found {stride}, {band}")
    system = unit_mass_system(stride + band)
    left = np.arange(stride)
    for offset in range(1, band + 1):
        contacts = _contact_force(eps, rc)
        contacts.setForceGroup(min(offset, MAX_FORCE_GROUPS) - 1)
        _add_pairs(contacts, np.c_[left, left + offset])
        system.addForce(contacts)
    return system


def build_system(
    chain,
    *,
    guard_gap=None,
    guard_k: float = DEFAULT_GUARD_K,
    masses=None,
    contact_pairs=None,
    nonbonded: bool = True,
    positions=None,
) -> ChainSystem:
    """Build the OpenMM System of ``chain``.

    Parameters
    ----------
    chain : Chain
    guard_gap : float, Quantity, None or False, nm
        Order-guard threshold; None: :func:`~openmm_chain.potentials.resolve_guard_gap`'s
        default (1e-3 of the spacing, at most 1/20 of the contact gap), False: no guard
        (then nothing stops two masses swapping).
    guard_k : float or Quantity, kJ/mol/nm^2
        Guard stiffness (default :data:`~openmm_chain.potentials.DEFAULT_GUARD_K`).
    masses : float, array_like or Quantity, shape (n,), amu, optional
        Particle masses; default 1 (the paper's unit masses). They do not change the
        equilibrium, only the dynamics.
    contact_pairs : array_like of int, shape (p, 2), optional
        Pairs whose repulsion is computed by the double-precision ``contacts``
        ``CustomBondForce`` instead of the ``CustomNonbondedForce`` (they are excluded
        there). The total energy is the same function either way.
    nonbonded : bool
        Include the ``CustomNonbondedForce`` (default). False leaves it out: then only the
        ``contact_pairs`` repel, which is exact only while no other pair is within the
        cutoff (the convergence stage of :mod:`openmm_chain.relax` checks that).
    positions : array_like or Quantity, shape (n,), nm, optional
        Initial x positions; default ``chain.x0``.

    Returns
    -------
    ChainSystem

    Raises
    ------
    TypeError
        ``chain`` is not a :class:`~openmm_chain.chain.Chain`.
    ValueError
        Bad ``guard_gap``, ``guard_k``, ``masses`` or ``contact_pairs``.

    Examples
    --------
    >>> from openmm_chain.chain import make_chain
    >>> from openmm_chain.networks import nearest_neighbour
    >>> cs = build_system(make_chain(nearest_neighbour(4), 0.5, rng=1))
    >>> cs.system.getNumParticles(), cs.xyz.shape, dict(cs.groups)["guard"]
    (4, (4, 3), 2)
    >>> cs.topology.getNumBonds(), cs.positions.unit.get_symbol()
    (3, 'nm')
    """
    import openmm

    from .chain import check_chain

    check_chain(chain)
    n = chain.n
    guard_gap = strip_units("guard_gap", guard_gap, "nm")
    guard_k = strip_units("guard_k", guard_k, "kJ/mol/nm^2")
    masses = strip_units("masses", masses, "amu")
    positions = strip_units("positions", positions, "nm")
    guard_gap = resolve_guard_gap(chain, guard_gap)
    if guard_gap is None:
        guard_gap = False
    guard_k = check_float("guard_k", guard_k, low=0.0, low_open=True)
    if masses is None:
        masses = np.ones(n)
    elif np.ndim(masses) == 0:
        masses = np.full(n, check_float("masses", masses, low=0.0, low_open=True))
    else:
        masses = check_array("masses", masses, shape=(n,))
        if np.any(masses <= 0):
            raise ValueError(f"masses: expected positive masses, found min {masses.min():g}")
    if contact_pairs is None:
        contact_pairs = np.empty((0, 2), dtype=np.int64)
    else:
        contact_pairs = np.sort(check_array("contact_pairs", contact_pairs, shape=(None, 2),
                                            dtype=np.int64), axis=1)
        if contact_pairs.size and (contact_pairs.min() < 0 or contact_pairs.max() >= n
                                   or np.any(contact_pairs[:, 0] == contact_pairs[:, 1])):
            raise ValueError(f"contact_pairs: expected pairs (i, j), i != j, of indices in "
                             f"[0, {n - 1}]")
    x = chain.x0 if positions is None else check_array("positions", positions, shape=(n,))

    system = openmm.System()
    for mass in masses:
        system.addParticle(float(mass))

    system.addForce(spring_force(chain))

    if nonbonded:
        repulsion = repulsion_force(chain)
        for i, j in contact_pairs:
            repulsion.addExclusion(int(i), int(j))
        system.addForce(repulsion)

    if guard_gap is not False:
        system.addForce(guard_force(n, guard_gap, guard_k))

    if contact_pairs.size:
        contacts = _contact_force(chain.eps, chain.cutoff)
        _add_pairs(contacts, contact_pairs)
        system.addForce(contacts)

    pos = np.zeros((n, 3))
    pos[:, 0] = x
    pos.setflags(write=False)
    masses = np.array(masses, dtype=float)
    masses.setflags(write=False)
    contact_pairs.setflags(write=False)
    return ChainSystem(
        system=system,
        xyz=pos,
        groups=FORCE_GROUPS,
        guard_gap=None if guard_gap is False else float(guard_gap),
        guard_k=guard_k,
        contact_pairs=contact_pairs,
        masses=masses,
        nonbonded=bool(nonbonded),
        parameters={"chain_gamma": chain.gamma, "chain_eps": chain.eps,
                    "chain_rc": chain.cutoff},
    )
