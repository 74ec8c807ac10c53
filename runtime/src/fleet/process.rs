//! Child processes of a fleet: an agent or a router started from the
//! `formation` executable, killed when its handle goes however the caller
//! ends, signalled on purpose (the fault campaign), its report read from the
//! last line it printed.

use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use nix::sys::signal::kill;
use nix::unistd::Pid;

pub use nix::sys::signal::Signal;

use super::agent::{AGENT_SPEC, AgentConfig, AgentReport};

/// A free TCP port on loopback, for a hub or a router.
pub fn free_port() -> Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("no free loopback port")?;
    Ok(l.local_addr()?.port())
}

/// Waits until something accepts TCP connections on loopback `port`.
pub fn wait_listening(port: u16, limit: Duration) -> Result<()> {
    let start = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        if start.elapsed() > limit {
            bail!("nothing listens on port {port} after {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(())
}

/// Where a child's log (its stderr) goes.
#[derive(Clone, Debug)]
pub enum Logs {
    /// This process's stderr.
    Inherit,
    /// `<dir>/<name>.log`, appended to, with the agents' own account of what
    /// happened (who left, who stopped) unless `RUST_LOG` says otherwise.
    Dir(PathBuf),
}

/// A child process, killed and reaped when dropped.
pub struct Proc {
    name: String,
    child: Child,
    log: Option<PathBuf>,
    killed: bool,
    /// Reads the child's stdout to its end and keeps the last line: a report.
    last_line: Option<JoinHandle<Option<String>>>,
}

impl Proc {
    /// Starts `cmd` as it is configured, with no stdin.
    pub fn spawn(cmd: &mut Command, name: impl Into<String>) -> Result<Proc> {
        let name = name.into();
        let child = cmd
            .stdin(Stdio::null())
            .spawn()
            .with_context(|| format!("cannot start {name}"))?;
        Ok(Proc {
            name,
            child,
            log: None,
            killed: false,
            last_line: None,
        })
    }

    /// Starts `exe args`, quiet: no stdin, stdout or stderr.
    pub fn quiet<S: AsRef<std::ffi::OsStr>>(exe: &Path, args: &[S]) -> Result<Proc> {
        let mut cmd = Command::new(exe);
        cmd.args(args).stdout(Stdio::null()).stderr(Stdio::null());
        Proc::spawn(&mut cmd, exe.display().to_string())
    }

    /// Starts `formation spawned` as the agent `spec`, which prints its report.
    pub fn agent(exe: &Path, spec: &AgentConfig, logs: &Logs) -> Result<Proc> {
        if spec.fleet_config.rules.is_some() {
            bail!("impairment rules set by a program reach in-process agents only");
        }
        let mut cmd = Command::new(exe);
        cmd.arg("spawned")
            .env(AGENT_SPEC, serde_json::to_string(spec)?);
        cmd.stdout(Stdio::piped());
        let mut p = Proc::logged(cmd, spec.part().name(), logs)?;
        let stdout = p.child.stdout.take().expect("piped");
        p.last_line = Some(std::thread::spawn(move || {
            std::io::BufReader::new(stdout)
                .lines()
                .map_while(Result::ok)
                .last()
        }));
        Ok(p)
    }

    /// Starts `formation router --listen <endpoint> [extra]`, logged as `name`, and waits until it listens.
    pub fn router(
        exe: &Path,
        name: &str,
        endpoint: &str,
        extra: &[&str],
        logs: &Logs,
    ) -> Result<Proc> {
        let port: u16 = endpoint
            .rsplit(':')
            .next()
            .and_then(|p| p.parse().ok())
            .ok_or_else(|| anyhow!("`{endpoint}` names no port"))?;
        let mut cmd = Command::new(exe);
        cmd.args(["router", "--listen", endpoint])
            .args(extra)
            .stdout(Stdio::null());
        let mut router = Proc::logged(cmd, name, logs)?;
        if let Err(e) = wait_listening(port, Duration::from_secs(20)) {
            let exited = router.try_exit()?;
            bail!(
                "the router did not start ({}): {e}{}",
                exited.map_or("still running".to_string(), |s| s.to_string()),
                router
                    .log
                    .as_ref()
                    .map_or(String::new(), |l| format!(", see {}", l.display()))
            );
        }
        Ok(router)
    }

    /// Starts `formation <args>` (`exe` is this executable), its stderr logged as `name`.
    pub fn formation(exe: &Path, args: &[String], name: &str, logs: &Logs) -> Result<Proc> {
        let mut cmd = Command::new(exe);
        cmd.args(args).stdout(Stdio::null());
        Proc::logged(cmd, name, logs)
    }

    fn logged(mut cmd: Command, name: impl Into<String>, logs: &Logs) -> Result<Proc> {
        let name = name.into();
        let log = match logs {
            Logs::Inherit => None,
            Logs::Dir(dir) => {
                let log = dir.join(format!("{name}.log"));
                let file = std::fs::OpenOptions::new()
                    .create(true)
                    .append(true)
                    .open(&log)
                    .with_context(|| format!("cannot write {}", log.display()))?;
                if std::env::var_os("RUST_LOG").is_none() {
                    cmd.env("RUST_LOG", "warn,formation=info,formation_runtime=info");
                }
                cmd.stderr(file);
                Some(log)
            }
        };
        let mut p = Proc::spawn(&mut cmd, name)?;
        p.log = log;
        Ok(p)
    }

    /// The name it was started under.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The child's log file, if it has one.
    pub fn log(&self) -> Option<&Path> {
        self.log.as_deref()
    }

    /// The child itself, for its pipes and exit status.
    pub fn child(&mut self) -> &mut Child {
        &mut self.child
    }

    /// Whether it was sent SIGKILL on purpose: its exit is then no failure.
    pub fn killed(&self) -> bool {
        self.killed
    }

    /// Sends it `signal` (SIGKILL marks it killed on purpose).
    pub fn signal(&mut self, signal: Signal) -> Result<()> {
        if self.try_exit()?.is_some() {
            bail!("{} has already exited", self.name);
        }
        // Not yet reaped: the pid is still this child's, it cannot be reused.
        let pid = i32::try_from(self.child.id()).context("a pid beyond i32")?;
        kill(Pid::from_raw(pid), signal).with_context(|| format!("cannot signal {}", self.name))?;
        self.killed |= signal == Signal::SIGKILL;
        Ok(())
    }

    /// Its exit status, if it has exited.
    pub fn try_exit(&mut self) -> Result<Option<ExitStatus>> {
        self.child
            .try_wait()
            .with_context(|| format!("cannot wait for {}", self.name))
    }

    /// Waits for it to exit by itself, for at most `limit`.
    pub fn wait_exit(&mut self, limit: Duration) -> Result<ExitStatus> {
        let start = Instant::now();
        loop {
            if let Some(status) = self.try_exit()? {
                return Ok(status);
            }
            if start.elapsed() > limit {
                bail!("{} did not end within {limit:?}", self.name);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Once it has exited: the report it printed, or why there is none.
    pub fn report(&mut self, status: ExitStatus) -> Result<AgentReport> {
        let name = &self.name;
        if !status.success() {
            bail!("{name} exited with {status}");
        }
        let line = self
            .last_line
            .take()
            .ok_or_else(|| anyhow!("{name} prints no report"))?
            .join()
            .map_err(|_| anyhow!("reading {name}'s report panicked"))?
            .ok_or_else(|| anyhow!("{name} printed no report"))?;
        serde_json::from_str(&line).with_context(|| format!("{name}'s report"))
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
