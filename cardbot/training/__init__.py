"""Training the language network: encoding examples, label-exact augmentation, the loop."""
