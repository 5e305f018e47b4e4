//! Reading stored files back, refusing any that changed since ingest.
//! A file may be a slice of an MCAP bag ([`crate::bag`]): reading it seeks
//! into the bag.

use object_store::ObjectStoreExt;
use object_store::path::Path as BlobPath;

use crate::sequences::FileRow;
use crate::{Error, Result, Store};

/// BLAKE3 of `bytes`, lower-case hex.
pub fn hash_hex(bytes: &[u8]) -> String {
    blake3::hash(bytes).to_hex().to_string()
}

/// The blob key of content with hash `blake3_hex` (content-addressed, so a
/// repeated or abandoned copy never corrupts anything).
pub fn blob_key(blake3_hex: &str) -> String {
    format!("sha/{}/{}", &blake3_hex[..2], blake3_hex)
}

impl Store {
    /// The bytes of a stored file, after checking its size and hash.
    pub async fn read_file(&self, file: &FileRow) -> Result<Vec<u8>> {
        let bytes = match file.storage.as_str() {
            "blob" => {
                let got = self
                    .blobs
                    .get(&BlobPath::from(file.location.as_str()))
                    .await?;
                got.bytes().await?.to_vec()
            }
            _ => {
                // A message inside an MCAP bag: seek into the bag.
                let slice = crate::bag::get_slice(&self.pool, file.id).await?;
                let path = file.location.clone();
                tokio::task::spawn_blocking(move || match slice {
                    Some(s) => crate::bag::read_slice_blocking(&s),
                    None => std::fs::read(&path).map_err(|e| Error::io(path, e)),
                })
                .await
                .map_err(|e| Error::Conflict(format!("file reader task failed: {e}")))??
            }
        };
        verify(file, &bytes)?;
        Ok(bytes)
    }

    /// Copy `bytes` into the blob store under their content hash.
    pub async fn put_blob(&self, blake3_hex: &str, bytes: Vec<u8>) -> Result<String> {
        let key = blob_key(blake3_hex);
        self.blobs
            .put(&BlobPath::from(key.as_str()), bytes.into())
            .await?;
        Ok(key)
    }
}

/// Check `bytes` against the size and hash recorded at ingest.
pub fn verify(file: &FileRow, bytes: &[u8]) -> Result<()> {
    if bytes.len() as i64 != file.size_bytes {
        return Err(Error::FileChanged {
            path: file.location.clone(),
            detail: format!(
                "size is {} bytes, was {} at ingest",
                bytes.len(),
                file.size_bytes
            ),
        });
    }
    let h = hash_hex(bytes);
    if h != file.blake3 {
        return Err(Error::FileChanged {
            path: file.location.clone(),
            detail: "content hash differs from the one recorded at ingest".into(),
        });
    }
    Ok(())
}
