//! Which CPUs the calling thread may run on: the agents pin themselves where
//! `lbcs-world run --placement` says, and the bench pins its peers and itself.

/// A thread's CPU mask as it was before [`pin_to_cpu`], to put back with [`SavedMask::restore`].
pub struct SavedMask(libc::cpu_set_t);

impl std::fmt::Debug for SavedMask {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SavedMask").finish_non_exhaustive()
    }
}

impl SavedMask {
    pub fn restore(&self) {
        // SAFETY: the mask is a valid cpu_set_t from sched_getaffinity, passed with its size.
        unsafe {
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &self.0);
        }
    }
}

fn current_mask() -> Option<libc::cpu_set_t> {
    // SAFETY: cpu_set_t is plain data; the call gets a valid pointer and its exact size.
    unsafe {
        let mut mask: libc::cpu_set_t = std::mem::zeroed();
        (libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut mask) == 0)
            .then_some(mask)
    }
}

/// The calling thread's CPU mask, to give another thread later with [`SavedMask::restore`]
/// (an agent's trace writer keeps the CPUs the agent had before it pinned itself).
pub fn saved_mask() -> Option<SavedMask> {
    current_mask().map(SavedMask)
}

/// The CPUs the calling thread may run on, in ascending order.
pub fn allowed_cpus() -> Option<Vec<usize>> {
    let mask = current_mask()?;
    Some(
        (0..libc::CPU_SETSIZE as usize)
            // SAFETY: `c` is below CPU_SETSIZE, inside the mask.
            .filter(|&c| unsafe { libc::CPU_ISSET(c, &mask) })
            .collect(),
    )
}

/// Pins the calling thread to `cpu`; the mask it had, or None where that failed (which only
/// costs speed).
pub fn pin_to_cpu(cpu: usize) -> Option<SavedMask> {
    let old = current_mask()?;
    // SAFETY: as in `current_mask`; CPU_SET indexes the mask's words as a slice, so a `cpu`
    // past its size panics instead of writing outside it.
    unsafe {
        let mut one: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut one);
        (libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &one) == 0)
            .then_some(SavedMask(old))
    }
}

/// Pins the calling thread to the (slot mod n)-th of the n CPUs it may run on; the CPU.
pub fn pin_to_cpu_slot(slot: usize) -> Option<usize> {
    let cpus = allowed_cpus()?;
    let cpu = *cpus.get(slot % cpus.len().max(1))?;
    pin_to_cpu(cpu).map(|_| cpu)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cpu_slot_pins_to_one_allowed_cpu_counting_round_them_and_the_mask_comes_back() {
        // A thread of its own: the pin must not narrow the other tests' threads.
        std::thread::spawn(|| {
            let allowed = allowed_cpus().expect("sched_getaffinity");
            let cpu = pin_to_cpu_slot(allowed.len() + 1).expect("sched_setaffinity");
            assert_eq!(cpu, allowed[1 % allowed.len()]);
            assert_eq!(allowed_cpus().unwrap(), [cpu]);
            let saved = pin_to_cpu(allowed[0]).expect("sched_setaffinity");
            assert_eq!(allowed_cpus().unwrap(), [allowed[0]]);
            saved.restore();
            assert_eq!(allowed_cpus().unwrap(), [cpu]);
        })
        .join()
        .unwrap();
    }
}
