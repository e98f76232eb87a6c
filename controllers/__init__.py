"""The paper's five attitude controllers behind one interface (controllers.base)."""
