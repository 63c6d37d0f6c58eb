//! stub
#[derive(clap::Args)]
pub struct PlanSpacingArgs {}
impl PlanSpacingArgs {
    pub fn run(self) -> anyhow::Result<()> {
        anyhow::bail!("not yet built")
    }
}
