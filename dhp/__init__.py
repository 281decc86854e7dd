"""The method: surrogate, identification, costs, TSK controller and critic, DHP, validation, CLI."""
