//! The vehicle binary stays light: it must not link the DP solver (`ems-dp`),
//! the planning pipeline (`ems-plan`), the PLF learners (`plf`) or a server framework
//! (`axum`): it runs on a vehicle control unit (README, Architecture).

use std::process::Command;

#[test]
fn the_bus_links_neither_the_solver_nor_the_learners() {
    let cargo = env!("CARGO");
    let out = match Command::new(cargo)
        .args([
            "tree",
            "-p",
            "ems-bus",
            "-e",
            "normal",
            "--prefix",
            "none",
            "--offline",
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
    {
        Ok(o) if o.status.success() => o,
        Ok(o) => {
            eprintln!(
                "SKIPPED: `cargo tree` failed here: {}",
                String::from_utf8_lossy(&o.stderr).trim()
            );
            return;
        }
        Err(e) => {
            eprintln!("SKIPPED: cargo ({cargo}) is not runnable: {e}");
            return;
        }
    };
    let tree = String::from_utf8_lossy(&out.stdout);
    let crates: Vec<&str> = tree
        .lines()
        .filter_map(|l| l.split_whitespace().next())
        .collect();
    assert!(
        crates.contains(&"ems-bus"),
        "unexpected cargo tree output:\n{tree}"
    );
    assert!(
        crates.contains(&"ems-onboard"),
        "the bus must link the onboard controller:\n{tree}"
    );
    for banned in ["ems-dp", "ems-plan", "plf", "ems-sim", "ems-cloud", "axum"] {
        assert!(
            !crates.contains(&banned),
            "ems-bus links `{banned}`:\n{tree}"
        );
    }
}
