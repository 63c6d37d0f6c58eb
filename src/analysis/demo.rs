//! stub
#[derive(clap::Args)]
pub struct DemoArgs {}
impl DemoArgs {
    pub fn run(self) -> anyhow::Result<()> {
        anyhow::bail!("not yet built")
    }
}
