//! A run builder for the two-process tests: one [`Rig`] (a scratch directory, a private bus,
//! a mode) builds plant-emulator's and target-rt's argument vectors, so that a test names
//! only what it changes (controller, cycles, `--set`s, extra arguments, files to write).
//!
//! ```no_run
//! use rig_tests::run::Rig;
//! let rig = Rig::lockstep("my-test");
//! let truth = rig.path("truth.csv");
//! let mut plant = rig.plant().truth(&truth).start();
//! let (code, out, err) = rig.target().controller("cascade").cycles(3000).run(120);
//! ```

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use crate::{bin, finish, private_bus, scratch, Proc};

/// The place and bus of one two-process test: its scratch directory, a bus private to it
/// and the mode both processes run in.
#[derive(Debug, Clone)]
pub struct Rig {
    /// The scratch directory ([`scratch`]).
    pub dir: PathBuf,
    /// The bus URL ([`private_bus`]).
    pub bus: String,
    /// `lockstep` or `realtime`.
    pub mode: String,
}

impl Rig {
    /// A rig in `mode` with a fresh scratch directory named after `name`.
    pub fn new(name: &str, mode: &str) -> Rig {
        Rig {
            dir: scratch(name),
            bus: private_bus(),
            mode: mode.to_owned(),
        }
    }

    /// [`Rig::new`] in lockstep.
    pub fn lockstep(name: &str) -> Rig {
        Rig::new(name, "lockstep")
    }

    /// `file` in the scratch directory.
    pub fn path(&self, file: &str) -> PathBuf {
        self.dir.join(file)
    }

    /// plant-emulator on this bus: `--bus`, `--mode`, `--http off` (unless [`Args::http`]).
    pub fn plant(&self) -> Args {
        Args::new(Bin::Plant, self)
    }

    /// target-rt on this bus: `--bus`, `--mode`, `--rt-priority 0`, `--http off` (unless
    /// [`Args::http`]).
    pub fn target(&self) -> Args {
        Args::new(Bin::Target, self).args(["--rt-priority", "0"])
    }
}

/// target-rt's arguments for controller `name`: `--controller NAME`, or `--controller-fmu
/// PATH` for a name `fmu:PATH`.
pub fn controller_args(name: &str) -> [String; 2] {
    match name.strip_prefix("fmu:") {
        Some(path) => ["--controller-fmu".into(), path.into()],
        None => ["--controller".into(), name.into()],
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Bin {
    Plant,
    Target,
}

/// The command line of one process of a [`Rig`], in the order given.
#[derive(Debug, Clone)]
#[must_use]
pub struct Args {
    bin: Bin,
    bus: String,
    args: Vec<String>,
    http: String,
    keep_preload: bool,
    stdout_null: bool,
}

impl Args {
    fn new(bin: Bin, rig: &Rig) -> Args {
        Args {
            bin,
            bus: rig.bus.clone(),
            args: vec!["--mode".into(), rig.mode.clone()],
            http: "off".into(),
            keep_preload: true,
            stdout_null: bin == Bin::Plant,
        }
    }

    /// `--http ADDR` instead of `--http off`.
    pub fn http(mut self, addr: std::net::SocketAddr) -> Args {
        self.http = addr.to_string();
        self
    }

    /// Without `LD_PRELOAD` in the environment (a process that loads libpython for an FMU
    /// itself).
    pub fn without_preload(mut self) -> Args {
        self.keep_preload = false;
        self
    }

    /// target-rt's stdout dropped and stderr inherited (as plant-emulator's always are),
    /// not piped: for a long run whose output the test does not read.
    pub fn inherit_output(mut self) -> Args {
        self.stdout_null = true;
        self
    }

    /// Appends one argument.
    pub fn arg(mut self, a: impl Into<String>) -> Args {
        self.args.push(a.into());
        self
    }

    /// Appends arguments.
    pub fn args<S: Into<String>>(mut self, a: impl IntoIterator<Item = S>) -> Args {
        self.args.extend(a.into_iter().map(Into::into));
        self
    }

    /// `--set NAME=VALUE`.
    pub fn set(self, assignment: impl Into<String>) -> Args {
        self.arg("--set").arg(assignment)
    }

    /// `--cycles N` (target-rt).
    pub fn cycles(self, n: u64) -> Args {
        self.arg("--cycles").arg(n.to_string())
    }

    /// target-rt's controller: `--controller NAME`, or `--controller-fmu PATH` for a name
    /// `fmu:PATH`.
    pub fn controller(self, name: &str) -> Args {
        self.args(controller_args(name))
    }

    /// `--report PATH` (target-rt's JSON run report).
    pub fn report(self, path: &Path) -> Args {
        self.path_arg("--report", path)
    }

    /// `--capture PATH` (target-rt's per-cycle CSV).
    pub fn capture(self, path: &Path) -> Args {
        self.path_arg("--capture", path)
    }

    /// `--truth PATH` (plant-emulator's ground truth CSV).
    pub fn truth(self, path: &Path) -> Args {
        self.path_arg("--truth", path)
    }

    fn path_arg(self, flag: &str, path: &Path) -> Args {
        self.arg(flag).arg(path.to_string_lossy().into_owned())
    }

    fn command(&self) -> Command {
        let mut c = Command::new(bin(match self.bin {
            Bin::Plant => "plant-emulator",
            Bin::Target => "target-rt",
        }));
        c.arg("--bus")
            .arg(&self.bus)
            .args(&self.args)
            .args(["--http", &self.http]);
        if !self.keep_preload {
            c.env_remove("LD_PRELOAD");
        }
        c
    }

    /// Starts the process. plant-emulator (and target-rt after [`Args::inherit_output`]):
    /// stdout dropped, stderr inherited (as [`crate::start_plant`]); target-rt: both piped
    /// for [`finish`] (as [`crate::spawn_target`]).
    pub fn start(self) -> Proc {
        let mut c = self.command();
        if self.stdout_null {
            c.stdout(Stdio::null()).stderr(Stdio::inherit());
        } else {
            c.stdout(Stdio::piped()).stderr(Stdio::piped());
        }
        let what = match self.bin {
            Bin::Plant => "starting plant-emulator",
            Bin::Target => "starting target-rt",
        };
        Proc(c.spawn().expect(what))
    }

    /// Starts the process and waits up to `secs` for it to exit ([`finish`]): its exit code,
    /// stdout and stderr.
    pub fn run(self, secs: u64) -> (i32, String, String) {
        finish(self.start(), secs)
    }
}
