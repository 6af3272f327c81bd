"""Sequential image classification (paper Appendix A-1): action = label, check = "correct?"."""
