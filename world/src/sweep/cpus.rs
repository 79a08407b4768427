//! Which CPUs each concurrent run of a sweep may use. A run pins its agents within the CPUs it
//! inherits (`lbcs::affinity::pin_to_cpu_slot` counts the allowed CPUs; `--placement auto`
//! packs the paper scenario's agents onto the first of them), so a run started with a narrowed
//! mask keeps its agents, monitor and world inside it. Giving every slot of the sweep its own
//! CPUs keeps concurrent runs from packing their agents onto the same CPU.

/// The CPU sets of `jobs` slots over the `cpus` this process may use: disjoint, as equal as
/// they can be, while there are as many CPUs as jobs; one CPU a slot, shared round-robin,
/// when there are more jobs than CPUs.
pub fn slots(cpus: &[usize], jobs: usize) -> Vec<Vec<usize>> {
    let n = cpus.len();
    if n == 0 {
        return vec![Vec::new(); jobs];
    }
    (0..jobs)
        .map(|s| match jobs <= n {
            true => cpus[s * n / jobs..(s + 1) * n / jobs].to_vec(),
            false => vec![cpus[s % n]],
        })
        .collect()
}

/// A `cpu_set_t` holding `cpus`; None for an empty list (leave the mask as it is).
pub fn mask(cpus: &[usize]) -> Option<libc::cpu_set_t> {
    if cpus.is_empty() {
        return None;
    }
    // SAFETY: cpu_set_t is plain data; CPU_SET indexes it as a slice, so a CPU number beyond
    // its size panics rather than writing outside it (and allowed CPUs are within it).
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for &c in cpus {
            libc::CPU_SET(c, &mut set);
        }
        Some(set)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slots_are_disjoint_while_there_are_cpus_enough() {
        assert_eq!(slots(&[0, 1], 1), [vec![0, 1]]);
        assert_eq!(slots(&[0, 1], 2), [vec![0], vec![1]]);
        assert_eq!(slots(&[0, 1, 2, 3], 2), [vec![0, 1], vec![2, 3]]);
        assert_eq!(slots(&[2, 5, 7], 2), [vec![2], vec![5, 7]]);
        assert_eq!(slots(&[0, 1], 3), [vec![0], vec![1], vec![0]]);
        assert_eq!(slots(&[], 2), [Vec::<usize>::new(), Vec::new()]);
    }
}
