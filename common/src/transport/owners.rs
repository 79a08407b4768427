//! Whose a domain is: the explanation when this process may not enter a run's domain. A run's
//! files are private to the user who started it (every lbcs process creates its files with
//! umask 077), so another user's process is refused by iceoryx2 with a bare `InternalError`;
//! this says whose run it is, or that iceoryx2's own directory is closed to this user.

use std::os::unix::fs::MetadataExt;
use std::path::Path;

use super::leftovers::{ROOT_PATH, files_with_prefix};
use crate::error::Failure;

/// Why this process cannot enter the domain of `prefix` (run `run_id`), if the machine shows
/// a reason that is not a fault: a refusal with exit 2, or None.
pub fn refusal(run_id: &str, prefix: &str) -> Option<Failure> {
    // SAFETY: geteuid cannot fail.
    let me = unsafe { libc::geteuid() };
    if let Some(owner) = foreign_owner(prefix, me) {
        return Some(Failure::bad_input(format!(
            "error: run `{run_id}` belongs to {}: a run's shared memory is private to the user who started it\n  fix: join the run as that user, or start a run of your own with `lbcs-world run`",
            user_name(owner)
        )));
    }
    closed_root(me).map(|owner| {
        Failure::bad_input(format!(
            "error: iceoryx2's directory {ROOT_PATH} belongs to {} and is closed to other users, so no lbcs process of yours can start on this machine\n  fix: have that user (or root) run `chmod 1777 {ROOT_PATH}`, or remove it while no run is under way",
            user_name(owner)
        ))
    })
}

/// The owner of the domain's files in /dev/shm (which every user may list), if not `me`.
fn foreign_owner(prefix: &str, me: u32) -> Option<u32> {
    files_with_prefix(prefix)
        .iter()
        .filter(|p| !p.to_string_lossy().ends_with(".global_mgmt"))
        .filter_map(|p| std::fs::metadata(p).ok())
        .map(|m| m.uid())
        .find(|&uid| uid != me)
}

/// The owner of iceoryx2's root directory, if it exists and this user may not work in it.
fn closed_root(me: u32) -> Option<u32> {
    let meta = std::fs::metadata(ROOT_PATH).ok()?;
    if meta.uid() == me || me == 0 || accessible(Path::new(ROOT_PATH)) {
        return None;
    }
    Some(meta.uid())
}

fn accessible(dir: &Path) -> bool {
    let Ok(c) = std::ffi::CString::new(dir.as_os_str().as_encoded_bytes()) else {
        return false;
    };
    // SAFETY: a NUL-terminated path; access only reads it.
    unsafe { libc::access(c.as_ptr(), libc::W_OK | libc::X_OK) == 0 }
}

/// `user `alice` (uid 1000)`, or `uid 1000` where the user has no name here.
fn user_name(uid: u32) -> String {
    let mut buf = vec![0 as libc::c_char; 4096];
    // SAFETY: plain data, filled by getpwuid_r below.
    let mut pwd: libc::passwd = unsafe { std::mem::zeroed() };
    let mut found: *mut libc::passwd = std::ptr::null_mut();
    // SAFETY: every pointer is valid for the call, the buffer's length is its own.
    let rc = unsafe { libc::getpwuid_r(uid, &mut pwd, buf.as_mut_ptr(), buf.len(), &mut found) };
    if rc != 0 || found.is_null() || pwd.pw_name.is_null() {
        return format!("uid {uid}");
    }
    // SAFETY: getpwuid_r found an entry whose name is a NUL-terminated string in `buf`.
    let name = unsafe { std::ffi::CStr::from_ptr(pwd.pw_name) };
    format!("user `{}` (uid {uid})", name.to_string_lossy())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn users_are_named_where_they_have_a_name() {
        assert_eq!(user_name(0), "user `root` (uid 0)");
        assert_eq!(user_name(4_000_000_000), "uid 4000000000");
    }

    #[test]
    fn a_domain_of_ones_own_is_no_refusal() {
        // A prefix nobody uses: no files, so no owner to speak of.
        assert!(refusal("nobody-here", "lbcs_ffffffffffffffff_no_such_").is_none());
    }
}
