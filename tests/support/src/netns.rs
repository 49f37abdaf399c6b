//! Hosts for end-to-end tests: Linux network namespaces joined to a hub
//! by veth pairs (`ip netns`, root):
//!
//! ```text
//!  host A 10.77.1.2 ──veth── 10.77.1.1 ┐
//!                                      host C (the hub)
//!  host B 10.77.2.2 ──veth── 10.77.2.1 ┘
//! ```

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn ip(args: &[&str]) -> bool {
    Command::new("ip")
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

fn ipx(args: &[&str]) {
    let out = Command::new("ip").args(args).output().expect("ip");
    assert!(
        out.status.success(),
        "ip {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Three namespaces; removed (with every process in them) on drop.
pub struct Hosts {
    pub names: [String; 3],
    pub children: Vec<Child>,
    tag: String,
}

impl Hosts {
    /// Three hosts named after `tag` (a letter or two, distinct for hosts
    /// that exist at once); None where `ip netns add` is not permitted.
    pub fn new(tag: &str) -> Option<Self> {
        let id = std::process::id() % 100_000;
        let names = [
            format!("pdk{tag}A{id}"),
            format!("pdk{tag}B{id}"),
            format!("pdk{tag}C{id}"),
        ];
        if !ip(&["netns", "add", &names[0]]) {
            return None;
        }
        let h = Self {
            names,
            children: Vec::new(),
            tag: tag.to_string(),
        };
        let [a, b, c] = &h.names;
        ipx(&["netns", "add", b]);
        ipx(&["netns", "add", c]);
        for (host, i, peer) in [(a, 1, "a"), (b, 2, "b")] {
            let (vh, vc) = (format!("v{tag}{peer}{id}"), format!("v{tag}{peer}c{id}"));
            ipx(&["link", "add", &vh, "type", "veth", "peer", "name", &vc]);
            ipx(&["link", "set", &vh, "netns", host]);
            ipx(&["link", "set", &vc, "netns", c]);
            let addr_h = format!("10.77.{i}.2/24");
            let addr_c = format!("10.77.{i}.1/24");
            ipx(&["-n", host, "addr", "add", &addr_h, "dev", &vh]);
            ipx(&["-n", c, "addr", "add", &addr_c, "dev", &vc]);
            ipx(&["-n", host, "link", "set", &vh, "up"]);
            ipx(&["-n", c, "link", "set", &vc, "up"]);
        }
        for n in &h.names {
            ipx(&["-n", n, "link", "set", "lo", "up"]);
        }
        Some(h)
    }

    /// Starts `paddock ARGS` inside host `i` (0 A, 1 B, 2 C); its stdout and
    /// stderr go to `log` with extensions out and err. Returns its index.
    pub fn spawn(&mut self, i: usize, args: &[&str], log: &Path) -> usize {
        let paddock = crate::paddock();
        self.spawn_program(i, paddock.to_str().unwrap(), args, log)
    }

    /// Starts `program ARGS` inside host `i`.
    pub fn spawn_program(&mut self, i: usize, program: &str, args: &[&str], log: &Path) -> usize {
        let err = std::fs::File::create(log.with_extension("err")).unwrap();
        let out = std::fs::File::create(log.with_extension("out")).unwrap();
        let child = Command::new("ip")
            .args(["netns", "exec", &self.names[i]])
            .arg(program)
            .args(args)
            .stdout(out)
            .stderr(err)
            .spawn()
            .expect("spawn");
        self.children.push(child);
        self.children.len() - 1
    }

    /// Takes host `host`'s (0 A, 1 B) link down or up.
    pub fn link(&self, host: usize, up: bool) {
        let id = std::process::id() % 100_000;
        let dev = format!("v{}{}{id}", self.tag, ["a", "b"][host]);
        ipx(&[
            "-n",
            &self.names[host],
            "link",
            "set",
            &dev,
            if up { "up" } else { "down" },
        ]);
    }

    /// Waits for child `k` to end.
    pub fn wait(&mut self, k: usize, limit: Duration) -> bool {
        let start = Instant::now();
        while start.elapsed() < limit {
            if self.children[k].try_wait().unwrap().is_some() {
                return true;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        false
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        for c in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
        for n in &self.names {
            // Processes still inside (the spawned paddock) die with `ip netns pids`.
            if let Ok(o) = Command::new("ip").args(["netns", "pids", n]).output() {
                for pid in String::from_utf8_lossy(&o.stdout).split_whitespace() {
                    let _ = Command::new("kill").args(["-9", pid]).status();
                }
            }
            ip(&["netns", "del", n]);
        }
    }
}
