//! `beacon-dr replay`.
#[derive(clap::Args)]
pub struct ReplayArgs {}
impl ReplayArgs {
    pub fn run(self) -> anyhow::Result<()> {
        anyhow::bail!("not yet built")
    }
}
