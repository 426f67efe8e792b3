//! `mate-rt tasks`: the registered tasks, one line each.

use anyhow::Result;
use mate_envs::Registry;
use std::io::Write;

pub fn run(reg: &Registry) -> Result<()> {
    writeln!(std::io::stdout(), "{:28} {:>6} {:>5} {:>4} {:>5} {:>8}", "id", "agents", "obs", "acts", "limit", "variants")?;
    for t in reg.tasks() {
        let d = t.dims;
        writeln!(
            std::io::stdout(),
            "{:28} {:>6} {:>5} {:>4} {:>5} {:>8}",
            t.id,
            d.n_agents,
            d.obs_dim,
            d.n_actions,
            d.episode_limit,
            t.variants.len()
        )?;
    }
    Ok(())
}
