//! The few POSIX calls std does not offer: signalling a whole process group, reading a child's
//! exit without reaping it, and tying a child's life to the launcher's.
//!
//! All `unsafe` in the crate is here.

use std::io;
use std::os::unix::process::CommandExt;
use std::process::Command;

use crate::report::ExitKind;

/// Makes the child the leader of its own process group, so that one `kill(-pgid)` reaches
/// everything it forks (a shell's children, a node's helpers) and a Ctrl-C at the terminal
/// reaches only the launcher, which then stops the nodes in order.
///
/// On Linux the child also gets `PR_SET_PDEATHSIG = SIGTERM`: if the launcher itself is
/// SIGKILLed and can supervise nothing, its nodes are still told to stop instead of running on
/// as orphans. SIGTERM rather than SIGKILL so a recorder can still close its bag.
pub(crate) fn prepare(cmd: &mut Command) {
    cmd.process_group(0);
    #[cfg(target_os = "linux")]
    {
        let parent = std::process::id();
        // SAFETY: the closure runs in the forked child between fork and exec. It calls only
        // prctl and getppid, both async-signal-safe, and allocates nothing (errors are built
        // from raw OS codes).
        unsafe {
            cmd.pre_exec(move || {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM, 0, 0, 0) == -1 {
                    return Err(io::Error::last_os_error());
                }
                // The launcher may have died between fork and prctl; then nobody would send
                // the death signal, so do not start at all.
                if libc::getppid() as u32 != parent {
                    return Err(io::Error::from_raw_os_error(libc::ESRCH));
                }
                Ok(())
            });
        }
    }
}

/// Sends `sig` to the process group led by `pgid`. A group that no longer exists is not an
/// error: stopping something already gone is the goal reached.
pub(crate) fn signal_group(pgid: u32, sig: i32) -> io::Result<()> {
    let Ok(pgid) = libc::pid_t::try_from(pgid) else {
        return Err(io::Error::from_raw_os_error(libc::EINVAL));
    };
    if pgid <= 1 {
        // kill(0) or kill(-1) would hit the launcher's own group or every process we may
        // signal: never.
        return Err(io::Error::from_raw_os_error(libc::EINVAL));
    }
    // SAFETY: kill has no memory-safety preconditions.
    let rc = unsafe { libc::kill(-pgid, sig) };
    if rc == 0 {
        return Ok(());
    }
    let err = io::Error::last_os_error();
    if err.raw_os_error() == Some(libc::ESRCH) {
        Ok(())
    } else {
        Err(err)
    }
}

/// Whether child `pid` has exited, without reaping it (`waitid(WNOWAIT)`).
///
/// Leaving the exited child a zombie until the session ends keeps its pid, and so its process
/// group id, reserved: signals sent to the group later can never reach an unrelated process
/// that was given a recycled pid. [`std::process::Child::wait`] reaps it at the end.
pub(crate) fn peek_exit(pid: u32) -> io::Result<Option<ExitKind>> {
    let id: libc::id_t = pid;
    // SAFETY: siginfo_t is plain data for which all-zero bytes are a valid value.
    let mut info: libc::siginfo_t = unsafe { std::mem::zeroed() };
    loop {
        // SAFETY: `info` is a valid, writable siginfo_t that outlives the call.
        let rc = unsafe {
            libc::waitid(
                libc::P_PID,
                id,
                &mut info,
                libc::WEXITED | libc::WNOHANG | libc::WNOWAIT,
            )
        };
        if rc == 0 {
            break;
        }
        let err = io::Error::last_os_error();
        if err.raw_os_error() != Some(libc::EINTR) {
            return Err(err);
        }
    }
    // SAFETY: waitid succeeded, so the SIGCHLD fields of the union are the ones written
    // (all zero when the child has not exited yet, thanks to the zeroed start).
    let (si_pid, status) = unsafe { (info.si_pid(), info.si_status()) };
    if si_pid == 0 {
        return Ok(None);
    }
    Ok(Some(match info.si_code {
        libc::CLD_EXITED => ExitKind::Code(status),
        _ => ExitKind::Signal(status),
    }))
}
