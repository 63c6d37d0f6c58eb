//! Streaming read/write of the `candump -l` / `candump -L` log format.
//! OWNER: frames helper.
