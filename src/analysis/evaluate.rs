//! stub
#[derive(clap::Args)]
pub struct EvaluateArgs {}
impl EvaluateArgs {
    pub fn run(self) -> anyhow::Result<()> {
        anyhow::bail!("not yet built")
    }
}
