"""The Katana 4xx controller's own protocol, the Katana Native Interface (KNI)."""
