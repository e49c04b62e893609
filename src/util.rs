//! Small helpers shared by every stage: atomic file output and progress bars.

use std::fs;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// A file that only appears at its final path once it is complete.
///
/// Writes go to a temporary file in the same directory; [`AtomicFile::commit`] renames it
/// into place. Dropping without committing removes the temporary file, so a failed run never
/// leaves a half-written output behind.
pub struct AtomicFile {
    tmp: tempfile::NamedTempFile,
    dest: PathBuf,
    _registered: cleanup::Registered,
}

impl AtomicFile {
    pub fn create(dest: impl AsRef<Path>) -> io::Result<Self> {
        let dest = dest.as_ref().to_path_buf();
        let dir = match dest.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        fs::create_dir_all(&dir)?;
        let name = dest
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "out".into());
        let tmp = tempfile::Builder::new()
            .prefix(&format!(".{name}."))
            .suffix(".tmp")
            .tempfile_in(&dir)?;
        let _registered = cleanup::register(tmp.path());
        Ok(Self {
            tmp,
            dest,
            _registered,
        })
    }

    pub fn path(&self) -> &Path {
        &self.dest
    }

    /// The open temporary file.
    pub fn file(&mut self) -> &mut fs::File {
        self.tmp.as_file_mut()
    }

    /// Flush, fsync and rename the temporary file to its destination.
    pub fn commit(self) -> io::Result<()> {
        let Self { tmp, dest, .. } = self;
        make_readable(tmp.path())?;
        tmp.as_file().sync_all()?;
        tmp.persist(&dest).map_err(|e| e.error)?;
        Ok(())
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.file().write(buf)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.file().flush()
    }
}

/// Temporary files are created owner-only (0600); an output gets the usual 0644.
pub fn make_readable(path: &Path) -> io::Result<()> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        fs::set_permissions(path, fs::Permissions::from_mode(0o644))?;
    }
    #[cfg(not(unix))]
    let _ = path;
    Ok(())
}

/// Write `bytes` to `dest` atomically.
pub fn write_atomic(dest: impl AsRef<Path>, bytes: &[u8]) -> io::Result<()> {
    let mut f = AtomicFile::create(dest)?;
    f.write_all(bytes)?;
    f.commit()
}

/// The absolute path `p` names once its missing folders exist: the longest existing prefix
/// resolved by the OS (links, `..`), the rest applied to it as `create_dir_all` will
/// (`missing/..` is the folder itself).
pub fn resolve_path(p: &Path) -> PathBuf {
    use std::path::Component;
    let Ok(abs) = std::path::absolute(p) else {
        return p.to_path_buf();
    };
    let parts: Vec<Component> = abs.components().collect();
    for k in (1..=parts.len()).rev() {
        let Ok(mut base) = parts[..k].iter().collect::<PathBuf>().canonicalize() else {
            continue;
        };
        for c in &parts[k..] {
            match c {
                Component::ParentDir => {
                    base.pop();
                }
                Component::Normal(n) => base.push(n),
                _ => {}
            }
        }
        return base;
    }
    abs
}

/// True when writing `output` would replace the file `input`: the same path once links and
/// `..` are resolved, or (on Unix) another hard link to it.
pub fn same_file(input: &Path, output: &Path) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        if let (Ok(a), Ok(b)) = (fs::metadata(input), fs::metadata(output)) {
            if (a.dev(), a.ino()) == (b.dev(), b.ino()) {
                return true;
            }
        }
    }
    resolve_path(input) == resolve_path(output)
}

/// What an output path may not be: checked by every tool before it writes anything.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutputKind {
    /// A file that will be created or replaced.
    File,
    /// A directory the tool writes files into (an input inside it might be overwritten).
    Dir,
}

/// Refuse an output that resolves ([`resolve_path`]) to one of the inputs, to another output
/// of the same run, or (for a directory output) to a directory that holds an input. Each entry
/// is `(flag, path)`; the error names both flags and the resolved path.
pub fn check_output_paths(
    inputs: &[(&str, &Path)],
    outputs: &[(&str, &Path, OutputKind)],
) -> Result<(), String> {
    let ins: Vec<(&str, PathBuf)> = inputs.iter().map(|(f, p)| (*f, resolve_path(p))).collect();
    let outs: Vec<(&str, PathBuf, OutputKind)> = outputs
        .iter()
        .map(|(f, p, k)| (*f, resolve_path(p), *k))
        .collect();
    for (i, (of, op, kind)) in outs.iter().enumerate() {
        for (j, (inf, ip)) in ins.iter().enumerate() {
            if op == ip || same_file(inputs[j].1, outputs[i].1) {
                return Err(format!(
                    "{of} {} is the input {inf} ({}); write to another path",
                    outputs[i].1.display(),
                    op.display()
                ));
            }
            if *kind == OutputKind::Dir && ip.starts_with(op) {
                return Err(format!(
                    "{of} {} holds the input {inf} {}; write to another directory",
                    outputs[i].1.display(),
                    ip.display()
                ));
            }
            if ip.is_dir() && op.starts_with(ip) && *kind == OutputKind::File && op.is_file() {
                // An existing file inside an input directory may itself be an input.
                return Err(format!(
                    "{of} {} would replace a file inside the input {inf} {}",
                    outputs[i].1.display(),
                    ip.display()
                ));
            }
        }
        for (of2, op2, _) in outs.iter().skip(i + 1) {
            if op == op2 {
                return Err(format!(
                    "{of} and {of2} are the same path ({}); give each output its own",
                    op.display()
                ));
            }
        }
    }
    Ok(())
}

/// The longest name accepted as one path component (a clip or sequence name).
pub const MAX_NAME_LEN: usize = 128;

/// Check that `name`, read from a file or a flag, is safe as one path component: 1 to
/// [`MAX_NAME_LEN`] characters of `A-Z a-z 0-9 _ - .`, not starting with `.` (no `..`, no
/// hidden or temporary names), so no separator, no absolute path and no traversal can come
/// from data. `Err` says what is wrong.
pub fn check_path_component(name: &str) -> Result<(), String> {
    if name.is_empty() {
        return Err("empty name".into());
    }
    if name.len() > MAX_NAME_LEN {
        return Err(format!(
            "name of {} bytes (at most {MAX_NAME_LEN})",
            name.len()
        ));
    }
    if name.starts_with('.') {
        return Err(format!("'{}' starts with '.'", name.escape_debug()));
    }
    if let Some(c) = name
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.')))
    {
        return Err(format!(
            "'{}' holds '{}' (allowed: A-Z a-z 0-9 _ - .)",
            name.escape_debug(),
            c.escape_debug()
        ));
    }
    Ok(())
}

/// How much a tool prints on stderr (`--quiet`, default, `--verbose`; see `crate::cli`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Verbosity {
    Quiet = 0,
    Normal = 1,
    Verbose = 2,
}

static VERBOSITY: std::sync::atomic::AtomicU8 = std::sync::atomic::AtomicU8::new(1);

/// Set the process's verbosity (the binaries do it from their flags).
pub fn set_verbosity(v: Verbosity) {
    VERBOSITY.store(v as u8, std::sync::atomic::Ordering::Relaxed);
}

/// The process's verbosity; `RATRACK_QUIET` (any value) is an alias for `--quiet`.
pub fn verbosity() -> Verbosity {
    if std::env::var_os("RATRACK_QUIET").is_some() {
        return Verbosity::Quiet;
    }
    match VERBOSITY.load(std::sync::atomic::Ordering::Relaxed) {
        0 => Verbosity::Quiet,
        1 => Verbosity::Normal,
        _ => Verbosity::Verbose,
    }
}

/// A progress bar on stderr, hidden when stderr is not a terminal or under `--quiet`
/// (`RATRACK_QUIET`), so logs and test output stay clean.
pub fn progress_bar(len: u64, what: &str) -> indicatif::ProgressBar {
    use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
    let pb = ProgressBar::new(len);
    if verbosity() == Verbosity::Quiet {
        pb.set_draw_target(ProgressDrawTarget::hidden());
    } else {
        pb.set_draw_target(ProgressDrawTarget::stderr_with_hz(10));
    }
    let style = ProgressStyle::with_template(
        "{prefix:>12} [{bar:30}] {pos}/{len} {per_sec} eta {eta} {msg}",
    )
    .unwrap_or_else(|_| ProgressStyle::default_bar())
    .progress_chars("=> ");
    pb.set_style(style);
    pb.set_prefix(what.to_string());
    pb
}

/// Temporary outputs (files and directories) that a signal must not leave behind: each
/// [`AtomicFile`], results staging directory, Rerun temporary and scratch directory registers
/// its path while it exists; the signal handler of [`interrupt`] removes them all.
pub mod cleanup {
    use std::path::{Path, PathBuf};
    use std::sync::atomic::{AtomicU64, Ordering};
    use std::sync::Mutex;

    static PATHS: Mutex<Vec<(u64, PathBuf)>> = Mutex::new(Vec::new());
    static NEXT: AtomicU64 = AtomicU64::new(0);

    /// A registered temporary path; dropping it unregisters the path (it was committed or
    /// removed by its owner).
    #[derive(Debug)]
    pub struct Registered(u64);

    pub fn register(path: &Path) -> Registered {
        let id = NEXT.fetch_add(1, Ordering::Relaxed);
        if let Ok(mut v) = PATHS.lock() {
            v.push((id, path.to_path_buf()));
        }
        Registered(id)
    }

    impl Drop for Registered {
        fn drop(&mut self) {
            if let Ok(mut v) = PATHS.lock() {
                v.retain(|(id, _)| *id != self.0);
            }
        }
    }

    /// The paths registered now.
    pub fn registered() -> Vec<PathBuf> {
        PATHS
            .lock()
            .map(|v| v.iter().map(|(_, p)| p.clone()).collect())
            .unwrap_or_default()
    }

    /// Remove every registered path (what the signal handler does before exiting).
    pub fn remove_all() {
        let paths = match PATHS.lock() {
            Ok(mut v) => std::mem::take(&mut *v),
            Err(_) => return,
        };
        for (_, p) in paths {
            let _ = if p.is_dir() {
                std::fs::remove_dir_all(&p)
            } else {
                std::fs::remove_file(&p)
            };
        }
    }
}

/// Ctrl-C (SIGINT) and SIGTERM.
///
/// * [`interrupt::install`] (long cooperative work: training): the first signal sets a flag
///   that the work polls at a safe point (a training step); a second one removes the
///   registered temporaries ([`cleanup`]) and exits at once with 130.
/// * [`interrupt::install_cleanup`] (every other tool): the first signal removes the
///   registered temporaries and exits with 130, so no partial output is left.
pub mod interrupt {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::{Arc, OnceLock};

    static FLAG: OnceLock<Arc<AtomicBool>> = OnceLock::new();

    /// Install the cooperative handler once per process and return its flag. `notice` is
    /// printed to stderr on the first signal (what will happen now).
    pub fn install(notice: &'static str) -> Result<Arc<AtomicBool>, String> {
        if let Some(f) = FLAG.get() {
            return Ok(f.clone());
        }
        let flag = Arc::new(AtomicBool::new(false));
        let f = flag.clone();
        ctrlc::set_handler(move || {
            if f.swap(true, Ordering::SeqCst) {
                super::cleanup::remove_all();
                eprintln!("\ninterrupted again: exiting now");
                std::process::exit(130);
            }
            eprintln!("\n{notice} (interrupt again to exit now)");
        })
        .map_err(|e| format!("cannot install the Ctrl-C handler: {e}"))?;
        Ok(FLAG.get_or_init(|| flag).clone())
    }

    /// Install the handler that removes the temporaries and exits with 130 (once per
    /// process; a failure to install is reported, not fatal).
    pub fn install_cleanup(tool: &'static str) {
        let flag = Arc::new(AtomicBool::new(true));
        if FLAG.set(flag).is_err() {
            return;
        }
        if let Err(e) = ctrlc::set_handler(move || {
            super::cleanup::remove_all();
            eprintln!("\n{tool}: interrupted; partial outputs removed");
            std::process::exit(130);
        }) {
            eprintln!("{tool}: warning: cannot install the Ctrl-C handler: {e}");
        }
    }
}

/// The binaries' allocator, mimalloc, tuned for the training step.
///
/// A training step builds and frees a few hundred MB of candle tensors (many of them 1–5 MB).
/// mimalloc gives freed memory back to the OS after its purge delay, and the next step faults
/// the pages in again, each one zeroed by the kernel: `perf` put `clear_page_erms` at a fifth of
/// the stepping thread's time. [`keep_freed_memory`] turns purging off, so freed memory stays
/// with the process for reuse. `cargo bench --bench train`, three alternating pairs of runs on
/// 2 cores: a stage-2 step took 304–362 ms with purging and 274–300 ms without, page faults
/// fell from 43,000 to 550, and the peak resident memory rose from 518 to 539 MB.
pub mod allocator {
    use std::ffi::{c_int, c_long};

    // mimalloc's C library is in every build (the binaries' allocator); name the crate so that
    // a binary or test that does not install it still links the symbols below.
    extern crate mimalloc;

    /// `mi_option_purge_delay` in mimalloc's `mi_option_e` (`mimalloc.h`, v2 and v3): the
    /// milliseconds before freed memory is returned to the OS, `-1` for never.
    const MI_OPTION_PURGE_DELAY: c_int = 15;

    extern "C" {
        // mimalloc's public option API (`mimalloc.h`); both only read or write an option slot.
        fn mi_option_set(option: c_int, value: c_long);
        fn mi_option_get(option: c_int) -> c_long;
    }

    /// Keep freed memory in the process (mimalloc's purge delay `-1`) unless the user set
    /// `MIMALLOC_PURGE_DELAY` (or its old name `MIMALLOC_RESET_DELAY`), which then wins.
    pub fn keep_freed_memory() {
        if std::env::var_os("MIMALLOC_PURGE_DELAY").is_none()
            && std::env::var_os("MIMALLOC_RESET_DELAY").is_none()
        {
            // SAFETY: sets one integer option of mimalloc; valid at any time, any thread.
            unsafe { mi_option_set(MI_OPTION_PURGE_DELAY, -1) }
        }
    }

    /// mimalloc's purge delay now, in milliseconds (`-1`: never).
    pub fn purge_delay_ms() -> c_long {
        // SAFETY: reads one integer option of mimalloc.
        unsafe { mi_option_get(MI_OPTION_PURGE_DELAY) }
    }

    #[cfg(test)]
    mod tests {
        use super::*;

        #[test]
        fn the_purge_delay_option_is_the_one_set() {
            if std::env::var_os("MIMALLOC_PURGE_DELAY").is_some()
                || std::env::var_os("MIMALLOC_RESET_DELAY").is_some()
            {
                return; // the user's value stands; nothing to compare against
            }
            // mimalloc v3's default purge delay is 1000 ms, a value no neighbouring option
            // has by default: a wrong option index (a reordered enum) fails here.
            assert_eq!(purge_delay_ms(), 1000);
            keep_freed_memory();
            assert_eq!(purge_delay_ms(), -1);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outputs_that_are_inputs_are_refused_through_dots_and_links() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let input = d.join("in.mcap");
        fs::write(&input, b"x").unwrap();
        fs::create_dir(d.join("sub")).unwrap();
        let dotted = d.join("sub/../in.mcap");
        assert!(check_output_paths(
            &[("INPUT", &input)],
            &[("--out", &dotted, OutputKind::File)]
        )
        .unwrap_err()
        .contains("is the input"));
        #[cfg(unix)]
        {
            let link = d.join("link.mcap");
            std::os::unix::fs::symlink(&input, &link).unwrap();
            assert!(check_output_paths(
                &[("INPUT", &input)],
                &[("--out", &link, OutputKind::File)]
            )
            .is_err());
        }
        let a = d.join("new/a.rrd");
        let a2 = d.join("new/./x/../a.rrd");
        assert!(check_output_paths(
            &[("INPUT", &input)],
            &[
                ("--out", &a, OutputKind::File),
                ("--rerun", &a2, OutputKind::File)
            ]
        )
        .unwrap_err()
        .contains("same path"));
        assert!(
            check_output_paths(&[("--gt", &input)], &[("--out", d, OutputKind::Dir)])
                .unwrap_err()
                .contains("holds the input")
        );
        let ok = d.join("out.mcap");
        assert!(
            check_output_paths(&[("INPUT", &input)], &[("--out", &ok, OutputKind::File)]).is_ok()
        );
    }

    #[test]
    fn path_components_from_data_are_checked() {
        for ok in ["delft_1", "clip-2.a", "A9"] {
            assert!(check_path_component(ok).is_ok(), "{ok}");
        }
        for bad in [
            "",
            ".",
            "..",
            "../x",
            "a/b",
            "/etc",
            "a\\b",
            ".hidden",
            "a b",
            "caf\u{e9}",
            "a\0b",
        ] {
            assert!(check_path_component(bad).is_err(), "{bad:?}");
        }
        assert!(check_path_component(&"x".repeat(MAX_NAME_LEN)).is_ok());
        assert!(check_path_component(&"x".repeat(MAX_NAME_LEN + 1)).is_err());
    }

    #[test]
    fn atomic_file_appears_only_on_commit() {
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("x.txt");
        {
            let mut f = AtomicFile::create(&dest).unwrap();
            f.write_all(b"partial").unwrap();
            assert!(!dest.exists());
            // dropped without commit
        }
        assert!(!dest.exists());
        assert_eq!(
            fs::read_dir(dir.path()).unwrap().count(),
            0,
            "temp file left behind"
        );
        write_atomic(&dest, b"done").unwrap();
        assert_eq!(fs::read(&dest).unwrap(), b"done");
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = fs::metadata(&dest).unwrap().permissions().mode() & 0o777;
            assert_eq!(mode, 0o644);
        }
    }
}
