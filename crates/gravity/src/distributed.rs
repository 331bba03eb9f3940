//! Tree gravity across ranks: GADGET's import/export pattern on a tree that spans ranks.
//!
//! Each rank walks the tree from [`Octree::build_distributed`] for its own groups. The tree
//! holds the global top nodes and every other rank's top leaves as placeholders with their
//! owners' boxes and multipoles, so the opening decisions are those of the serial walk. Where
//! the serial walk would open a placeholder (or use a remote leaf particle by particle), the
//! group is **exported** to the placeholder's owner: its box, the smallest previous
//! acceleration of its particles (the relative criterion's bound) and its targets' positions.
//! The owner walks that subtree for the group with the same code, sums the lists for each
//! target and sends the partial accelerations, potentials and interaction counts back. Every
//! target thus gets the serial walk's interactions; only the order of the sum differs, by
//! round-off.
//!
//! With adaptive softening (`GravityParams::adaptive_softening`) the tree carries every
//! particle's spline support ([`Octree::set_smoothing_lengths_distributed`]: the placeholders'
//! largest supports come from their owners, so the opening decisions stay the serial walk's),
//! and an export carries its group's largest support and each target's own.
//!
//! Two all-to-all exchanges per evaluation (exports, then results); the volume is a header of
//! 9 f64 per exported group and owner (10 with adaptive softening), 1 per placeholder it opens
//! and 3 per target out (4 with adaptive softening), and 5 per target back ([`treesph_core::comm::Communicator::bytes_sent`] measures it).

use crate::barnes_hut::{target_slots, GravityParams, GroupWalk, Scratch};
use crate::softening::SPLINE_SOFTENING_FACTOR;
use glam::DVec3;
use rayon::prelude::*;
use treesph_core::comm::{bytes_to_f64s, f64s_to_bytes, Communicator};
use treesph_core::Targets;
use treesph_octree::Octree;

/// Header of an exported group's record: target and top-leaf counts, box centre and half
/// edges, the smallest previous acceleration, and with adaptive softening the group's support.
const fn header(adaptive: bool) -> usize {
    if adaptive {
        10
    } else {
        9
    }
}

/// Adds tree-gravity acceleration and potential at this rank's targets (caller's order, as
/// [`crate::TreeGravity::add_gravity`]) on a tree from [`Octree::build_distributed`], with
/// every rank's particles as sources. Collective. Returns each local particle's interactions
/// (caller's order; 0 for non-targets): the cost a decomposition balances. With
/// `params.adaptive_softening` the tree must carry the supports
/// ([`Octree::set_smoothing_lengths_distributed`]).
pub fn add_gravity_distributed<C: Communicator + ?Sized>(
    comm: &C,
    tree: &Octree,
    params: &GravityParams,
    targets: Targets<'_>,
    previous_acceleration: Option<&[DVec3]>,
    acceleration: &mut [DVec3],
    potential: &mut [f64],
) -> Vec<u64> {
    assert!(tree.has_multipoles(), "gravity needs a tree built with multipoles");
    let distribution = tree.distribution().expect("a tree from Octree::build_distributed");
    assert_eq!(acceleration.len(), tree.len());
    assert_eq!(potential.len(), tree.len());
    let g = params.gravitational_constant;
    let order = tree.order();
    let nodes = tree.nodes();
    let is_target = target_slots(tree, targets).unwrap_or_else(|| vec![true; tree.len()]);
    let adaptive = params.adaptive_softening;
    assert!(
        !adaptive || tree.slot_smoothing_lengths().len() == tree.len(),
        "adaptive softening needs the supports set on the tree"
    );
    let walk = GroupWalk::new(tree, params);
    let support = SPLINE_SOFTENING_FACTOR * params.softening;
    // A target's own support: its smoothing length with adaptive softening, else the fixed one.
    let support_of = |s: usize| if adaptive { tree.slot_smoothing_lengths()[s] } else { support };
    // Each exported target: its position, and with adaptive softening its support.
    let per_target = if adaptive { 4 } else { 3 };
    let a_old = |s: usize| previous_acceleration.map_or(0.0, |a| a[order[s] as usize].length());

    // Local walks: each group's own interactions, and the placeholders it must export to.
    struct Walked {
        group: u32,
        results: Vec<(DVec3, f64, u64)>,
        exports: Vec<u32>,
        a_old: f64,
        support: f64,
    }
    let groups: Vec<u32> = tree
        .groups(params.group_size)
        .into_iter()
        .filter(|&g| {
            let node = &nodes[g as usize];
            (node.first..node.first + node.count).any(|s| is_target[s as usize])
        })
        .collect();
    let walked: Vec<Walked> = groups
        .par_iter()
        .map_init(Scratch::default, |scratch, &group| {
            let node = &nodes[group as usize];
            let slots = node.first as usize..(node.first + node.count) as usize;
            let min_a_old = slots.clone().map(a_old).fold(f64::INFINITY, f64::min);
            let group_support = walk.group_support(group as usize);
            scratch.clear();
            let mut exports = Vec::new();
            let own_start = treesph_core::cpu::widest(
                #[inline(always)]
                || {
                    walk.collect_range(
                        0..nodes.len(),
                        group as usize,
                        node.box_centre,
                        node.box_half,
                        group_support,
                        min_a_old,
                        scratch,
                        |n| exports.push(n as u32),
                    )
                },
            );
            let interactions = (scratch.sources() - 1) as u64;
            walk.prepare(node.box_centre, scratch);
            let results = slots
                .enumerate()
                .map(|(k, s)| {
                    if !is_target[s] {
                        return (DVec3::ZERO, 0.0, 0);
                    }
                    let point = tree.slot_positions()[s];
                    let (a, p) = walk.evaluate_target(point, Some(own_start + k), support_of(s), scratch);
                    (a, p, interactions)
                })
                .collect();
            Walked { group, results, exports, a_old: min_a_old, support: group_support }
        })
        .collect();

    // Exports, one record per (group, owner): [targets, top leaves, box centre, box half,
    // a_old, group support], the top leaves, then the targets' positions (and supports).
    let ranks = comm.size();
    let mut outgoing: Vec<Vec<f64>> = vec![Vec::new(); ranks];
    // For each rank, which (walked group, targets) each of its records answers, in order.
    let mut sent: Vec<Vec<usize>> = vec![Vec::new(); ranks];
    for (w, walked_group) in walked.iter().enumerate() {
        if walked_group.exports.is_empty() {
            continue;
        }
        let node = &nodes[walked_group.group as usize];
        let slots = node.first as usize..(node.first + node.count) as usize;
        let targets: Vec<usize> = slots.filter(|&s| is_target[s]).collect();
        // The placeholders by owner (once per group, not once per rank).
        let mut remote: Vec<(u32, u32)> = walked_group
            .exports
            .iter()
            .filter_map(|&n| distribution.remote_node(n as usize))
            .map(|r| (r.owner, r.top_leaf))
            .collect();
        remote.sort_unstable();
        for chunk in remote.chunk_by(|a, b| a.0 == b.0) {
            let owner = chunk[0].0 as usize;
            let leaves: Vec<u32> = chunk.iter().map(|r| r.1).collect();
            let record = &mut outgoing[owner];
            record.push(targets.len() as f64);
            record.push(leaves.len() as f64);
            record.extend(node.box_centre.to_array());
            record.extend(node.box_half.to_array());
            record.push(walked_group.a_old);
            if adaptive {
                record.push(walked_group.support);
            }
            record.extend(leaves.iter().map(|&l| l as f64));
            for &s in &targets {
                record.extend(tree.slot_positions()[s].to_array());
                if adaptive {
                    record.push(support_of(s));
                }
            }
            sent[owner].push(w);
        }
    }
    let incoming = comm.all_to_all(outgoing.iter().map(|r| f64s_to_bytes(r)).collect());

    // Imported groups: walk the named subtrees of this rank for each, and answer per target
    // [a, potential, interactions].
    let replies: Vec<Vec<u8>> = incoming
        .iter()
        .map(|bytes| {
            let data = bytes_to_f64s(bytes);
            let mut records = Vec::new();
            let mut at = 0;
            while at < data.len() {
                let (targets, leaves) = (data[at] as usize, data[at + 1] as usize);
                let len = header(adaptive) + leaves + per_target * targets;
                records.push(&data[at..at + len]);
                at += len;
            }
            let answers: Vec<Vec<f64>> = records
                .par_iter()
                .map_init(Scratch::default, |scratch, record| {
                    let (targets, leaves) = (record[0] as usize, record[1] as usize);
                    let box_centre = DVec3::new(record[2], record[3], record[4]);
                    let box_half = DVec3::new(record[5], record[6], record[7]);
                    let min_a_old = record[8];
                    let group_support = if adaptive { record[9] } else { support };
                    let start = header(adaptive);
                    scratch.clear();
                    for &leaf in &record[start..start + leaves] {
                        let root = distribution
                            .local_root(leaf as usize)
                            .expect("an export names a top leaf of the rank it is sent to");
                        let subtree = root..nodes[root].next as usize;
                        treesph_core::cpu::widest(
                            #[inline(always)]
                            || {
                                walk.collect_range(
                                    subtree,
                                    usize::MAX,
                                    box_centre,
                                    box_half,
                                    group_support,
                                    min_a_old,
                                    scratch,
                                    |_| unreachable!("a rank's own subtrees hold no placeholders"),
                                )
                            },
                        );
                    }
                    let interactions = scratch.sources() as f64;
                    walk.prepare(box_centre, scratch);
                    let mut answer = Vec::with_capacity(5 * targets);
                    for t in 0..targets {
                        let p = &record[start + leaves + per_target * t..];
                        let point = DVec3::new(p[0], p[1], p[2]);
                        let target_support = if adaptive { p[3] } else { support };
                        let (a, phi) = walk.evaluate_target(point, None, target_support, scratch);
                        answer.extend([a.x, a.y, a.z, phi, interactions]);
                    }
                    answer
                })
                .collect();
            f64s_to_bytes(&answers.concat())
        })
        .collect();
    let answered = comm.all_to_all(replies);

    // Add the remote parts, rank by rank, to the walked groups' own results.
    let mut walked = walked;
    for (owner, bytes) in answered.iter().enumerate() {
        let data = bytes_to_f64s(bytes);
        let mut at = 0;
        for &w in &sent[owner] {
            let walked_group = &mut walked[w];
            let node = &nodes[walked_group.group as usize];
            for (k, s) in (node.first as usize..(node.first + node.count) as usize).enumerate() {
                if !is_target[s] {
                    continue;
                }
                let r = &data[at..at + 5];
                let result = &mut walked_group.results[k];
                result.0 += DVec3::new(r[0], r[1], r[2]);
                result.1 += r[3];
                result.2 += r[4] as u64;
                at += 5;
            }
        }
        assert_eq!(at, data.len(), "one answer per exported target");
    }

    let mut interactions = vec![0; tree.len()];
    for walked_group in &walked {
        let first = nodes[walked_group.group as usize].first as usize;
        for (k, &(a, p, c)) in walked_group.results.iter().enumerate() {
            if is_target[first + k] {
                let i = order[first + k] as usize;
                acceleration[i] += g * a;
                potential[i] += g * p;
                interactions[i] = c;
            }
        }
    }
    interactions
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::barnes_hut::{Opening, TreeGravity};
    use rand::{Rng, SeedableRng};
    use treesph_core::comm::{run_on_threads, SingleRank};
    use treesph_octree::{TopTree, TopTreeConfig, TreeConfig};

    fn plummer(n: usize, seed: u64) -> (Vec<DVec3>, Vec<f64>) {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let positions = (0..n)
            .map(|_| {
                let u: f64 = rng.gen_range(0.01..0.99);
                let r = 1.0 / (u.powf(-2.0 / 3.0) - 1.0).sqrt();
                let z: f64 = rng.gen_range(-1.0..1.0);
                let phi: f64 = rng.gen_range(0.0..std::f64::consts::TAU);
                let s = (1.0 - z * z).sqrt();
                r * DVec3::new(s * phi.cos(), s * phi.sin(), z)
            })
            .collect();
        (positions, vec![1.0 / n as f64; n])
    }

    /// The serial tree's accelerations and potentials.
    fn serial(
        params: &GravityParams,
        positions: &[DVec3],
        masses: &[f64],
        previous: Option<&[DVec3]>,
        supports: Option<&[f64]>,
    ) -> (Vec<DVec3>, Vec<f64>) {
        let mut tree =
            Octree::build(positions, Some(masses), TreeConfig { leaf_size: params.leaf_size, multipoles: true })
                .unwrap();
        if let Some(supports) = supports {
            tree.set_smoothing_lengths(supports);
        }
        let (mut a, mut p) = (vec![DVec3::ZERO; positions.len()], vec![0.0; positions.len()]);
        tree.add_gravity(params, Targets::All, previous, &mut a, &mut p);
        (a, p)
    }

    /// Per rank: the global indices it owns and their accelerations and potentials, with the
    /// bytes it sent.
    type RankResult = (Vec<usize>, Vec<DVec3>, Vec<f64>, u64);

    fn distributed(
        ranks: usize,
        params: &GravityParams,
        positions: &[DVec3],
        masses: &[f64],
        previous: Option<&[DVec3]>,
        supports: Option<&[f64]>,
        every_other_target: bool,
    ) -> Vec<RankResult> {
        let top_config = TopTreeConfig { min_split: params.group_size.max(params.leaf_size), leaves_per_rank: 16 };
        run_on_threads(ranks, |comm| {
            let start: Vec<DVec3> = positions.iter().skip(comm.rank()).step_by(ranks).copied().collect();
            let top = TopTree::build(comm, &start, &vec![1.0; start.len()], top_config).unwrap();
            let owned: Vec<usize> = (0..positions.len())
                .filter(|&i| top.leaves[top.leaf_of(positions[i]).unwrap()].owner as usize == comm.rank())
                .collect();
            let p: Vec<DVec3> = owned.iter().map(|&i| positions[i]).collect();
            let m: Vec<f64> = owned.iter().map(|&i| masses[i]).collect();
            let prev: Option<Vec<DVec3>> = previous.map(|a| owned.iter().map(|&i| a[i]).collect());
            let config = TreeConfig { leaf_size: params.leaf_size, multipoles: true };
            let mut tree = Octree::build_distributed(comm, &top, &p, Some(&m), config).unwrap();
            if let Some(supports) = supports {
                let local: Vec<f64> = owned.iter().map(|&i| supports[i]).collect();
                tree.set_smoothing_lengths_distributed(comm, &local);
            }
            let (mut a, mut phi) = (vec![DVec3::ZERO; p.len()], vec![0.0; p.len()]);
            let list: Vec<u32> = (0..p.len() as u32).filter(|i| i % 2 == 0).collect();
            let targets = if every_other_target { Targets::Only(&list) } else { Targets::All };
            add_gravity_distributed(comm, &tree, params, targets, prev.as_deref(), &mut a, &mut phi);
            (owned, a, phi, comm.bytes_sent())
        })
    }

    fn worst_relative_difference(ranks: &[RankResult], a: &[DVec3], phi: &[f64], only_even_local: bool) -> f64 {
        let mut worst: f64 = 0.0;
        for (owned, ra, rphi, _) in ranks {
            for (k, &i) in owned.iter().enumerate() {
                if only_even_local && k % 2 == 1 {
                    assert_eq!(ra[k], DVec3::ZERO, "a non-target is left alone");
                    continue;
                }
                worst = worst.max((ra[k] - a[i]).length() / a[i].length());
                worst = worst.max((rphi[k] - phi[i]).abs() / phi[i].abs());
            }
        }
        worst
    }

    #[test]
    fn forces_on_any_rank_count_equal_the_serial_trees_to_round_off() {
        // The ranks hold the serial tree's nodes bit for bit, so they open the same nodes; the
        // sums differ only in order. 1e-12 relative is a few thousand round-offs of the
        // largest terms of sums of ~10^3 interactions: a wrong opening decision or a lost or
        // doubled node gives 1e-4 or more.
        let (positions, masses) = plummer(6000, 7);
        let params = GravityParams { softening: 0.01, ..Default::default() };
        let (a, phi) = serial(&params, &positions, &masses, None, None);
        for ranks in [1, 2, 3, 4] {
            let result = distributed(ranks, &params, &positions, &masses, None, None, false);
            assert_eq!(result.iter().map(|r| r.0.len()).sum::<usize>(), positions.len());
            let worst = worst_relative_difference(&result, &a, &phi, false);
            assert!(worst < 1e-12, "{ranks} ranks: worst relative difference {worst:e}");
            if ranks > 1 {
                assert!(result.iter().all(|r| r.3 > 0), "every rank exported something");
            }
        }
        // Single rank through the same code path, with no thread ranks at all.
        let top =
            TopTree::build(&SingleRank, &positions, &vec![1.0; positions.len()], TopTreeConfig::default()).unwrap();
        let tree = Octree::build_distributed(
            &SingleRank,
            &top,
            &positions,
            Some(&masses),
            TreeConfig { leaf_size: 4, multipoles: true },
        )
        .unwrap();
        let (mut a1, mut p1) = (vec![DVec3::ZERO; positions.len()], vec![0.0; positions.len()]);
        add_gravity_distributed(&SingleRank, &tree, &params, Targets::All, None, &mut a1, &mut p1);
        assert_eq!(a1, a, "one rank, one list per group: the serial bits");
        assert_eq!(p1, phi);
    }

    #[test]
    fn the_relative_criterion_and_partial_targets_match_the_serial_walk_across_ranks() {
        let (positions, masses) = plummer(4000, 8);
        let geometric = GravityParams { softening: 0.01, ..Default::default() };
        let (previous, _) = serial(&geometric, &positions, &masses, None, None);
        let params = GravityParams { softening: 0.01, opening: Opening::relative(0.005, 0.5), ..Default::default() };
        let (a, phi) = serial(&params, &positions, &masses, Some(&previous), None);
        let result = distributed(3, &params, &positions, &masses, Some(&previous), None, true);
        let worst = worst_relative_difference(&result, &a, &phi, true);
        assert!(worst < 1e-12, "worst relative difference {worst:e}");
    }

    #[test]
    fn adaptive_softening_across_ranks_matches_the_serial_walk() {
        // Supports that grow outwards, as h does in a sphere (0.6 of the radius plus a floor):
        // the walks open nodes within each node's largest support, which a placeholder learns
        // from its owner. The bar is the fixed-softening one (order of the sums only). Measured
        // when written: placeholders left without their owners' supports gave 1.7e-4 on three
        // ranks, targets exported with their group's support instead of their own 6.9e-2.
        let (positions, masses) = plummer(4000, 9);
        let supports: Vec<f64> = positions.iter().map(|x| 0.02 + 0.6 * x.length()).collect();
        let params = GravityParams { softening: 0.01, adaptive_softening: true, ..Default::default() };
        let (a, phi) = serial(&params, &positions, &masses, None, Some(&supports));
        let fixed = serial(&GravityParams { adaptive_softening: false, ..params }, &positions, &masses, None, None);
        let softened = a.iter().zip(&fixed.0).map(|(x, y)| (*x - *y).length() / y.length()).fold(0.0, f64::max);
        assert!(softened > 1e-2, "the supports change the forces ({softened:e}), so the test sees them");
        for ranks in [2, 3] {
            let result = distributed(ranks, &params, &positions, &masses, None, Some(&supports), ranks == 3);
            let worst = worst_relative_difference(&result, &a, &phi, ranks == 3);
            assert!(worst < 1e-12, "{ranks} ranks: worst relative difference {worst:e}");
        }
    }

    #[test]
    fn mixed_precision_across_ranks_matches_the_serial_walk_to_f32_round_off() {
        // Each rank rounds its share of a group's lists to f32 about the same group centre, so
        // the ranks' sums differ from the serial mixed walk's by f32 round-off (the integration
        // test measures up to 6e-6 for one force against f64), not by 1e-12 as in f64. 5e-5 is
        // that with margin, and 20× below a lost or doubled node (1e-3 of a force and more).
        let (positions, masses) = plummer(4000, 10);
        let params = GravityParams { softening: 0.01, precision: crate::Precision::Mixed, ..Default::default() };
        let (a, phi) = serial(&params, &positions, &masses, None, None);
        let double = GravityParams { precision: crate::Precision::Double, ..params };
        let (a64, _) = serial(&double, &positions, &masses, None, None);
        let rounding = a.iter().zip(&a64).map(|(x, y)| (*x - *y).length() / y.length()).fold(0.0, f64::max);
        assert!(rounding > 0.0 && rounding < 5e-5, "mixed against f64, serial: {rounding:e}");
        for ranks in [2, 3] {
            let result = distributed(ranks, &params, &positions, &masses, None, None, ranks == 3);
            let worst = worst_relative_difference(&result, &a, &phi, ranks == 3);
            eprintln!("mixed precision, {ranks} ranks: {worst:.1e} from the serial walk ({rounding:.1e} serial f64)");
            assert!(worst < 5e-5, "{ranks} ranks: worst relative difference {worst:e}");
        }
    }
}
