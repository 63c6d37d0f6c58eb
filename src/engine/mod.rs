//! Dead-reckoning engine. OWNER: lead.
