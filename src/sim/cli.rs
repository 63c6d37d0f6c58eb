//! `beacon-dr simulate`.
#[derive(clap::Args)]
pub struct SimulateArgs {}
impl SimulateArgs {
    pub fn run(self) -> anyhow::Result<()> {
        anyhow::bail!("not yet built")
    }
}
